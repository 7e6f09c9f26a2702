"""TLS for `--scheduler tls://HOST:PORT` (issue 23): dask's own security (`distributed.Security`,
mutual TLS) from the certificate options or dask's configuration, and the bounded connection
probe for a TLS scheduler.

    sec = scheduler_security("tls://10.0.0.5:8786",
                             {"ca_file": "ca.pem", "cert": "client.pem", "key": "client-key.pem"})
    probe_tls("tls://10.0.0.5:8786", sec, timeout=15)   # UserError in one line, or returns

Where an option is not given, dask's configuration supplies it: the keys
`distributed.comm.tls.ca-file`, `distributed.comm.tls.client.cert`,
`distributed.comm.tls.client.key` (environment: DASK_DISTRIBUTED__COMM__TLS__CA_FILE,
DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT, DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY). dask's
TLS is always mutual: the scheduler asks every client and worker for a certificate signed by
the cluster's CA, so a client needs one too, and it is asked for here before any connection.

Every failure is one line (UserError, exit 2): no TLS handshake within the timeout, a
scheduler certificate this CA does not trust or that has expired, a client certificate the
scheduler refuses (another CA, expired), a plain-TCP scheduler given as tls:// and the
reverse (``speaks_tls``, used by the tcp:// probe).
"""

from __future__ import annotations

import os
import socket
import ssl
import struct
import time
from urllib.parse import urlsplit

from ..core.errors import UserError, arg

__all__ = ["dask_greeting", "scheduler_security", "probe_tls", "speaks_tls", "TLS_OPTIONS"]

# option -> (Security field, dask config key, environment variable)
TLS_OPTIONS = {
    "--tls-ca-file": ("tls_ca_file", "distributed.comm.tls.ca-file",
                      "DASK_DISTRIBUTED__COMM__TLS__CA_FILE"),
    "--tls-cert": ("tls_client_cert", "distributed.comm.tls.client.cert",
                   "DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT"),
    "--tls-key": ("tls_client_key", "distributed.comm.tls.client.key",
                  "DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY"),
}
_ARG = {"--tls-ca-file": "ca_file", "--tls-cert": "cert", "--tls-key": "key"}


def _scheme(address):
    return urlsplit(address).scheme if "://" in address else "tcp"


def scheduler_security(scheduler, tls=None):
    """The `distributed.Security` for connecting to `scheduler` (None: plain TCP, dask's default).

    Parameters
    ----------
    scheduler : str or None
        The --scheduler address (None or "sequential": no cluster to connect to).
    tls : dict or None
        {"ca_file", "cert", "key"}: paths of PEM files (None entries: dask's configuration).

    Returns
    -------
    distributed.Security or None

    Raises
    ------
    UserError
        A certificate option without a tls:// scheduler, a tls:// scheduler without a CA or a
        client certificate, a file that cannot be read, a key that does not fit its certificate.
    """
    given = {opt: (tls or {}).get(k) for opt, k in _ARG.items()}
    given = {k: v for k, v in given.items() if v is not None}
    if not scheduler or scheduler == "sequential" or _scheme(scheduler) != "tls":
        if given:
            named = [arg("tls", _ARG[o]) for o in given]
            raise UserError(f"{', '.join(named)} need{'s' if len(given) == 1 else ''} "
                            f"{arg('scheduler')} tls://HOST:PORT (got "
                            f"{'no ' + arg('scheduler') if not scheduler else arg('scheduler') + ' ' + scheduler}); "
                            "allowed: certificate options only with a TLS scheduler")
        return None
    from distributed import Security
    sec = Security(require_encryption=True, **{TLS_OPTIONS[o][0]: str(v) for o, v in given.items()})
    for opt in ("--tls-ca-file", "--tls-cert"):
        field, key, env = TLS_OPTIONS[opt]
        if not getattr(sec, field):
            what = ("the cluster's CA certificate (to check the scheduler's)" if opt == "--tls-ca-file"
                    else "this client's certificate (dask's TLS is mutual: the scheduler asks for it)")
            raise UserError(f"{arg('scheduler')} {scheduler} needs {what}: give "
                            f"{arg('tls', _ARG[opt])} FILE.pem (or set "
                            f"dask's {key}, environment {env})")
    for opt, (field, key, _) in TLS_OPTIONS.items():
        path = getattr(sec, field)
        if path and "\n" not in path:       # dask also takes the PEM text itself
            src = arg("tls", _ARG[opt]) if opt in given else key
            if not os.path.isfile(path):
                raise UserError(f"{src} '{path}' is not a file; allowed: a PEM file")
            if not os.access(path, os.R_OK):
                raise UserError(f"{src} '{path}' cannot be read (permission denied)")
    try:
        sec.get_connection_args("client")["ssl_context"]
    except ssl.SSLError as exc:
        ca, cert, key = (arg("tls", k) for k in ("ca_file", "cert", "key"))
        raise UserError(f"{arg('scheduler')} {scheduler}: the TLS files do not load "
                        f"({_ssl_reason(exc)}): {ca} and {cert} must be PEM certificates and "
                        f"{key} the private key of {cert}") from None
    except (OSError, ValueError) as exc:
        raise UserError(f"{arg('scheduler')} {scheduler}: the TLS files do not load "
                        f"({getattr(exc, 'strerror', None) or exc})") from None
    return sec


def _ssl_reason(exc):
    r = getattr(exc, "verify_message", None) or getattr(exc, "reason", None) or str(exc)
    return " ".join(str(r).replace("_", " ").lower().split())


def _host_port(address, what):
    u = urlsplit(address)
    try:
        host, port = u.hostname, u.port
    except ValueError:
        host = port = None
    if not host or not port:
        raise UserError(f"{what} is malformed; allowed: tls://HOST:PORT (e.g. tls://10.0.0.5:8786)")
    return host, port


def dask_greeting(sock, left):
    """Read the first frame a dask scheduler sends on a new connection (plain or TLS).

    Parameters
    ----------
    sock : socket.socket or ssl.SSLSocket
    left : callable
        Seconds left until the caller's deadline (raises socket.timeout when none are): every
        recv is bounded by it.

    Returns
    -------
    int or None
        The frame's length in bytes, None when its 8-byte header is no dask frame length.
        A closed connection raises ConnectionResetError.
    """
    def read(n):
        buf = b""
        while len(buf) < n:
            sock.settimeout(left())
            chunk = sock.recv(min(n - len(buf), 1 << 16))
            if not chunk:
                raise ConnectionResetError("the server closed the connection")
            buf += chunk
        return buf
    (n,) = struct.unpack("Q", read(8))
    if not 0 < n <= 1 << 20:
        return None
    read(n)
    return n


def probe_tls(address, security, timeout):
    """Connect to a tls:// address, complete the TLS handshake (both certificates checked) and
    read the scheduler's first dask message, all within `timeout` s.

    Parameters
    ----------
    address : str
        tls://HOST:PORT.
    security : distributed.Security
        From `scheduler_security`.
    timeout : float
        Seconds for all of it.

    Raises
    ------
    UserError
        One line naming the address and what failed.
    """
    what = f"{arg('scheduler')} {address}"
    host, port = _host_port(address, what)
    ctx = security.get_connection_args("client")["ssl_context"]
    deadline = time.monotonic() + timeout

    def left():
        t = deadline - time.monotonic()
        if t <= 0:
            raise socket.timeout()
        return t

    stage = "connect"
    try:
        with socket.create_connection((host, port), timeout=timeout) as raw:
            # a plain dask scheduler speaks first; a TLS server waits for the client's hello
            raw.settimeout(min(0.5, left()))
            try:
                first = raw.recv(8, socket.MSG_PEEK)
            except socket.timeout:
                first = b""
            if first:
                raise UserError(f"{what} answers in plain TCP, not TLS (a scheduler started "
                                "without --tls-* options?); use tcp://HOST:PORT for it, or start "
                                "it with TLS (docs/sweep.md, \"Security\")")
            stage = "handshake"
            raw.settimeout(left())
            with ctx.wrap_socket(raw, server_hostname=None) as s:
                stage = "greeting"
                if dask_greeting(s, left) is None:
                    raise UserError(f"{what} completes TLS but does not speak the dask protocol; "
                                    "give the scheduler's address (usually port 8786)")
    except UserError:
        raise
    except socket.timeout:
        if stage == "greeting":
            raise UserError(f"{what}: TLS handshake done but no dask greeting within {timeout:g} s "
                            f"(not a dask scheduler?); {arg('connect_timeout')} sets the limit") from None
        raise UserError(f"{what}: no TLS handshake within {timeout:g} s (a silent port, or not a "
                        f"TLS dask scheduler); {arg('connect_timeout')} sets the limit") from None
    except ssl.SSLCertVerificationError as exc:
        raise UserError(f"{what}: the scheduler's certificate is not accepted ({_ssl_reason(exc)}); "
                        f"it must be signed by the CA of {arg('tls', 'ca_file')} ({security.tls_ca_file}) "
                        "and be valid now") from None
    except ssl.SSLError as exc:
        reason = _ssl_reason(exc)
        if _refuses_certificate(reason):
            raise UserError(f"{what}: the scheduler refused this client's certificate ({reason}); "
                            f"{arg('tls', 'cert')} must be signed by the cluster's CA and be valid "
                            "now") from None
        if stage == "greeting":      # closed (or broke off) without a word on certificates
            raise UserError(_NO_GREETING.format(what=what, why=reason)) from None
        raise UserError(f"{what}: TLS handshake failed ({reason}): not a TLS dask scheduler "
                        "(a tcp:// one?)") from None
    except (ConnectionResetError, BrokenPipeError) as exc:
        if stage == "greeting":
            # a refused certificate comes as a TLS alert (above); a bare close is no refusal
            # (issue 28: a TLS server that is not dask was reported as refusing the certificate)
            raise UserError(_NO_GREETING.format(what=what, why=exc.strerror or exc)) from None
        raise UserError(f"{what}: the connection was closed during the TLS handshake (not a TLS "
                        "dask scheduler?)") from None
    except OSError as exc:
        raise UserError(f"{what}: cannot connect ({exc.strerror or exc}); start one with "
                        "`dask scheduler --protocol tls ...` (docs/sweep.md, \"Security\")") from None


_NO_GREETING = ("{what} completes TLS but closed the connection without a dask greeting "
                "({why}): not a dask scheduler; give the scheduler's address (usually port 8786)")
# the TLS alerts with which a server refuses the client's certificate (RFC 8446, 6.2)
_CERT_ALERTS = ("bad certificate", "unsupported certificate", "certificate revoked",
                "certificate expired", "certificate unknown", "unknown ca", "access denied",
                "certificate required", "handshake failure", "decrypt error")


def _refuses_certificate(reason):
    """Whether an SSLError's reason is a TLS alert refusing this client's certificate."""
    return "alert" in reason and any(a in reason for a in _CERT_ALERTS)


def speaks_tls(host, port, timeout):
    """Whether host:port answers a TLS client hello (a TLS server is silent until then, so a
    tcp:// probe of one sees a silent port). Certificates are not checked: only the question
    "is it TLS" is asked, and nothing is sent after the handshake.

    Parameters
    ----------
    host : str
    port : int
    timeout : float
        Seconds for the connection and the handshake.

    Returns
    -------
    bool
    """
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.check_hostname = False
    ctx.verify_mode = ssl.CERT_NONE
    try:
        with socket.create_connection((host, port), timeout=timeout) as raw:
            raw.settimeout(timeout)
            with ctx.wrap_socket(raw, server_hostname=None):
                return True
    except ssl.SSLError as exc:
        return "alert" in _ssl_reason(exc)      # the server answered in TLS, then refused us
    except OSError:
        return False
