"""Issue 23: `--scheduler tls://HOST:PORT` with dask's own mutual TLS, on 127.0.0.1 only.

Certificates are made here (tests/tls_certs.py: a cluster CA signing the scheduler's, the
worker's and the client's, another CA, expired ones); the TLS scheduler and its worker are
subprocesses (tests/dask_procs.py), stopped at the end. Checked: a sweep on the TLS cluster
equals the local cluster's bit for bit; `claims` works from dask's environment variables; every
wrong certificate, a plain scheduler given as tls:// and the reverse, a silent port: one line,
exit 2, bounded; a worker without a (valid) certificate cannot join; the local cluster listens
on loopback only.
"""

import json
import socket
import ssl
import subprocess
import sys
import threading
import time
from types import SimpleNamespace

import pytest

from nwmr_cosim.cli import main
from nwmr_cosim.montecarlo.sweep import load_config, read_results, run_sweep

from dask_procs import Procs, env_with

pytest.importorskip("cryptography")
from tls_certs import CA  # noqa: E402
from sweep_configs import sweep_toml

CONFIG = sweep_toml(samples=4, seed=23)

CLAIMS = ["--periods", "0.01", "--varrho", "0.04", "--sensing", "exact"]


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tls")
    ca, other = CA(d, "cluster"), CA(d, "other")
    c = SimpleNamespace(dir=d, ca=ca.cert_path, other_ca=other.cert_path)
    c.scheduler, c.scheduler_key = ca.issue("scheduler")
    c.worker, c.worker_key = ca.issue("worker")
    c.client, c.client_key = ca.issue("client")
    c.client_expired, c.client_expired_key = ca.issue("client", expired=True)
    c.scheduler_expired, c.scheduler_expired_key = ca.issue("scheduler", expired=True)
    c.foreign, c.foreign_key = other.issue("client")
    return c


@pytest.fixture(scope="module")
def tls_cluster(certs, tmp_path_factory):
    """A mutual-TLS scheduler and one worker with certificates of the cluster CA."""
    d = tmp_path_factory.mktemp("tls_cluster")
    with Procs(d) as procs:
        addr = procs.scheduler("--tls-ca-file", str(certs.ca), "--tls-cert", str(certs.scheduler),
                               "--tls-key", str(certs.scheduler_key), protocol="tls")
        assert addr.startswith("tls://127.0.0.1:")
        procs.worker(addr, "--tls-ca-file", str(certs.ca), "--tls-cert", str(certs.worker),
                     "--tls-key", str(certs.worker_key), name="good")
        sec = _security(certs)
        procs.wait_workers(addr, 1, security=sec)
        yield SimpleNamespace(addr=addr, procs=procs, security=sec, dir=d)


def _security(certs):
    from distributed import Security
    return Security(tls_ca_file=str(certs.ca), tls_client_cert=str(certs.client),
                    tls_client_key=str(certs.client_key), require_encryption=True)


@pytest.fixture
def config_path(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(CONFIG)
    return p


def _tls(ca, cert, key):
    return ["--tls-ca-file", str(ca), "--tls-cert", str(cert), "--tls-key", str(key)]


def _one_line(capsys, argv, rc_expected, *needles, limit=30):
    t0 = time.monotonic()
    rc = main(argv)
    took = time.monotonic() - t0
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("nwmr-cosim:")]
    assert rc == rc_expected, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in lines[0], err
    assert took < limit, (took, lines[0])
    return lines[0]


def _no_row(d):
    return not (d / "results.csv").exists() or read_results(d / "results.csv")[0] == []


# -- a sweep and a claims map over mutual TLS -----------------------------------------------------
@pytest.mark.slow
def test_a_sweep_on_a_mutual_tls_scheduler_equals_the_local_cluster_bit_for_bit(
        tls_cluster, certs, config_path, tmp_path):
    ref = tmp_path / "local"
    run_sweep(load_config(config_path), ref, workers=2, progress=False, figures=False)
    out = tmp_path / "tls"
    assert main(["sweep", str(config_path), "-o", str(out), "--scheduler", tls_cluster.addr,
                 *_tls(certs.ca, certs.client, certs.client_key)]) == 0
    a, b = read_results(ref / "results.csv")[0], read_results(out / "results.csv")[0]
    assert len(a) == 8
    # floats are written with repr (exact), so equal parsed values are equal bits
    assert [{k: v for k, v in r.items() if k != "wall_time"} for r in a] == \
           [{k: v for k, v in r.items() if k != "wall_time"} for r in b]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run"]["executor"] == f"dask scheduler {tls_cluster.addr}"


@pytest.mark.slow
def test_claims_on_the_tls_scheduler_from_dasks_environment_variables(tls_cluster, certs,
                                                                      tmp_path):
    ref = tmp_path / "seq"
    assert main(["claims", "-o", str(ref), *CLAIMS, "--workers", "0"]) == 0
    env = env_with(DASK_DISTRIBUTED__COMM__TLS__CA_FILE=certs.ca,
                   DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT=certs.client,
                   DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY=certs.client_key)
    out = tmp_path / "tls"
    r = subprocess.run([sys.executable, "-m", "nwmr_cosim.cli", "claims", "-o", str(out), *CLAIMS,
                        "--scheduler", tls_cluster.addr], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"on dask scheduler {tls_cluster.addr}" in r.stdout
    assert (out / "claims.json").read_bytes() == (ref / "claims.json").read_bytes()


# -- wrong certificates: one line, exit 2, nothing recorded ---------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("case", ["other CA", "expired"])
def test_a_client_certificate_the_scheduler_does_not_accept_is_one_line(case, tls_cluster, certs,
                                                                        config_path, tmp_path,
                                                                        capsys):
    cert, key = ((certs.foreign, certs.foreign_key) if case == "other CA"
                 else (certs.client_expired, certs.client_expired_key))
    out = tmp_path / "o"
    line = _one_line(capsys, ["sweep", str(config_path), "-o", str(out), "--scheduler",
                              tls_cluster.addr, "--connect-timeout", "5",
                              *_tls(certs.ca, cert, key)],
                     2, tls_cluster.addr, "refused this client's certificate")
    if case == "expired":
        assert "expired" in line
    assert _no_row(out)
    cl = tmp_path / "c"
    _one_line(capsys, ["claims", "-o", str(cl), *CLAIMS, "--scheduler", tls_cluster.addr,
                       "--connect-timeout", "5", *_tls(certs.ca, cert, key)],
              2, "refused this client's certificate")
    assert not (cl / "runs.jsonl").exists()


@pytest.mark.slow
def test_a_scheduler_certificate_of_another_ca_is_one_line(tls_cluster, certs, config_path,
                                                          tmp_path, capsys):
    _one_line(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"), "--scheduler",
                       tls_cluster.addr, "--connect-timeout", "5",
                       *_tls(certs.other_ca, certs.client, certs.client_key)],
              2, "the scheduler's certificate is not accepted", "certificate", "other-ca.pem")


@pytest.mark.slow
def test_a_tls_scheduler_given_as_tcp_is_one_line(tls_cluster, config_path, tmp_path, capsys):
    plain = tls_cluster.addr.replace("tls://", "tcp://")
    _one_line(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"), "--scheduler", plain,
                       "--connect-timeout", "1"], 2, plain, "speaks TLS", limit=10)


@pytest.mark.slow
def test_a_worker_without_a_valid_certificate_cannot_join(tls_cluster, certs):
    procs, addr = tls_cluster.procs, tls_cluster.addr
    tries = [procs.worker(addr, "--tls-ca-file", str(certs.ca), "--death-timeout", "5",
                          name="no-cert"),
             procs.worker(addr, "--tls-ca-file", str(certs.ca), "--tls-cert", str(certs.foreign),
                          "--tls-key", str(certs.foreign_key), "--death-timeout", "5",
                          name="other-ca")]
    deadline = time.monotonic() + 90
    while any(p.poll() is None for p in tries) and time.monotonic() < deadline:
        time.sleep(0.2)
    for p in tries:
        assert p.poll() is not None, procs.log(p)[-3000:]       # gave up within its death timeout
    from dask.distributed import Client
    with Client(addr, timeout="20s", security=tls_cluster.security) as c:
        names = {w["name"] for w in c.scheduler_info(n_workers=-1)["workers"].values()}
    assert names == {"good"}
    # and the scheduler itself refuses a TLS client without a certificate: no dask greeting
    ctx = ssl.create_default_context(cafile=str(certs.ca))
    ctx.check_hostname = False
    host, port = addr[len("tls://"):].rsplit(":", 1)
    with socket.create_connection((host, int(port)), timeout=10) as raw:
        with ctx.wrap_socket(raw) as s:
            s.settimeout(10)
            try:
                got = s.recv(8)
            except (ssl.SSLError, ConnectionResetError) as exc:
                got = exc
    assert not isinstance(got, bytes) or got == b"", got
    assert "certificate required" in str(got).lower().replace("_", " ") or got == b"", got


# -- fast: without a TLS cluster ------------------------------------------------------------------
def test_a_plain_scheduler_given_as_tls_is_one_line(certs, config_path, tmp_path, capsys):
    import logging
    from dask.distributed import LocalCluster
    with LocalCluster(n_workers=0, processes=False, protocol="tcp", host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.CRITICAL) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        addr = cluster.scheduler_address.replace("tcp://", "tls://")
        _one_line(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"), "--scheduler",
                           addr, "--connect-timeout", "2", *_tls(certs.ca, certs.client,
                                                                 certs.client_key)],
                  2, addr, "plain TCP, not TLS")


class _TLSServer:
    """A TLS server on 127.0.0.1 with a given certificate (or a silent TCP port with None):
    it completes handshakes and then says nothing."""

    def __init__(self, cert=None, key=None):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.ctx = None
        if cert:
            self.ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
            self.ctx.load_cert_chain(str(cert), str(key))
        self.stop, self.conns = threading.Event(), []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while not self.stop.is_set():
            try:
                c, _ = self.sock.accept()
            except OSError:
                continue
            self.conns.append(c)
            if self.ctx is not None:
                c.settimeout(2)
                try:
                    self.conns.append(self.ctx.wrap_socket(c, server_side=True))
                except (OSError, ssl.SSLError):
                    pass

    def close(self):
        self.stop.set()
        self.thread.join(5)
        for c in self.conns:
            c.close()
        self.sock.close()


class _ClosingTLSServer(_TLSServer):
    """A TLS server that is not dask: it completes the handshake, then closes the connection
    (with close_notify, or dropping the TCP connection)."""

    def __init__(self, cert, key, notify):
        self.notify = notify
        super().__init__(cert, key)

    def _serve(self):
        while not self.stop.is_set():
            try:
                c, _ = self.sock.accept()
            except OSError:
                continue
            c.settimeout(2)
            try:
                t = self.ctx.wrap_socket(c, server_side=True)
                if self.notify:
                    t.unwrap().close()
                else:
                    t.close()
            except (OSError, ssl.SSLError):
                c.close()


@pytest.mark.parametrize("notify", [True, False])
def test_a_tls_server_that_is_not_dask_and_closes_is_not_a_refused_certificate(
        notify, certs, config_path, tmp_path, capsys):
    # before: "the scheduler refused this client's certificate" (issue 28, item 17)
    srv = _ClosingTLSServer(certs.scheduler, certs.scheduler_key, notify)
    try:
        line = _one_line(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"),
                                  "--scheduler", f"tls://127.0.0.1:{srv.port}",
                                  "--connect-timeout", "2",
                                  *_tls(certs.ca, certs.client, certs.client_key)],
                         2, f"127.0.0.1:{srv.port}", "not a dask scheduler", limit=10)
    finally:
        srv.close()
    assert "refused" not in line and "certificate" not in line, line
    assert _no_row(tmp_path / "o")


@pytest.mark.parametrize("kind", [pytest.param("silent", marks=pytest.mark.slow),
                                  "expired scheduler certificate"])
def test_a_tls_port_without_a_valid_dask_scheduler_is_one_line(kind, certs, config_path,
                                                               tmp_path, capsys):
    srv = (_TLSServer() if kind == "silent"
           else _TLSServer(certs.scheduler_expired, certs.scheduler_expired_key))
    try:
        needle = ("no TLS handshake within 1 s" if kind == "silent"
                  else "certificate has expired")
        _one_line(capsys, ["sweep", str(config_path), "-o", str(tmp_path / "o"), "--scheduler",
                           f"tls://127.0.0.1:{srv.port}", "--connect-timeout", "1",
                           *_tls(certs.ca, certs.client, certs.client_key)],
                  2, f"127.0.0.1:{srv.port}", needle, limit=10)
    finally:
        srv.close()
    assert _no_row(tmp_path / "o")


def test_tls_options_are_checked_before_anything_is_written(certs, config_path, tmp_path, capsys):
    o = tmp_path / "o"
    base = ["sweep", str(config_path), "-o", str(o)]
    tls = "tls://127.0.0.1:9"
    _one_line(capsys, base + ["--scheduler", "tcp://127.0.0.1:9", "--tls-ca-file", str(certs.ca)],
              2, "--tls-ca-file needs --scheduler tls://")
    _one_line(capsys, base + ["--workers", "0", "--tls-cert", str(certs.client)], 2,
              "--tls-cert needs --scheduler tls://", "no --scheduler")
    _one_line(capsys, base + ["--scheduler", tls], 2, "needs the cluster's CA", "--tls-ca-file",
              "DASK_DISTRIBUTED__COMM__TLS__CA_FILE")
    _one_line(capsys, base + ["--scheduler", tls, "--tls-ca-file", str(certs.ca)], 2,
              "needs this client's certificate", "--tls-cert")
    _one_line(capsys, base + ["--scheduler", tls, *_tls(certs.ca, tmp_path / "nope.pem",
                                                        certs.client_key)],
              2, "--tls-cert", "nope.pem' is not a file")
    _one_line(capsys, base + ["--scheduler", tls, *_tls(certs.ca, certs.client, certs.worker_key)],
              2, "the TLS files do not load", "key values mismatch")
    _one_line(capsys, ["claims", "-o", str(o), "--scheduler", tls, "--tls-ca-file", str(certs.ca)],
              2, "needs this client's certificate")
    assert not o.exists()


def test_dask_config_supplies_what_the_options_do_not(certs):
    import dask
    from nwmr_cosim.montecarlo.security import scheduler_security
    with dask.config.set({"distributed.comm.tls.ca-file": str(certs.ca),
                          "distributed.comm.tls.client.cert": str(certs.client),
                          "distributed.comm.tls.client.key": str(certs.client_key)}):
        sec = scheduler_security("tls://127.0.0.1:8786", {"key": None})
        assert (sec.tls_ca_file, sec.tls_client_cert) == (str(certs.ca), str(certs.client))
        sec = scheduler_security("tls://127.0.0.1:8786", {"cert": str(certs.foreign),
                                                          "key": str(certs.foreign_key)})
        assert sec.tls_client_cert == str(certs.foreign)       # an option wins over the config
        assert sec.require_encryption


# -- the local cluster ---------------------------------------------------------------------------
@pytest.mark.slow
def test_the_local_cluster_listens_on_loopback_only(config_path):
    import psutil
    from nwmr_cosim.montecarlo.execute import DaskDriver
    drv = DaskDriver(load_config(config_path), workers=2)
    try:
        me = psutil.Process()
        # this process (scheduler, nannies, HTTP server) and the worker processes only:
        # other subprocesses of the test session are not the local cluster
        worker_procs = [psutil.Process(n.process.process.pid) for n in drv.cluster.workers.values()]
        procs = [me] + worker_procs + [c for n in worker_procs for c in n.children(recursive=True)]
        listening = [(p.pid, c.laddr.ip, c.laddr.port) for p in procs
                     for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
        workers = set(drv.client.scheduler_info()["workers"])
    finally:
        drv.close()
    assert len(workers) == 2 and len(listening) >= 3, listening   # scheduler + 2 workers at least
    assert all(ip in ("127.0.0.1", "::1") for _, ip, _ in listening), listening


# -- the commands of docs/sweep.md, "A mutual-TLS cluster", as written ----------------------------
def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _doc_commands():
    from dask_procs import ROOT
    text = (ROOT / "docs" / "sweep.md").read_text()
    part = text.split("### A mutual-TLS cluster", 1)[1].split("\n### ", 1)[0]
    return [ln[4:] for ln in part.splitlines() if ln.startswith("    ") and ln.strip()]


@pytest.mark.exhaustive
@pytest.mark.slow
def test_the_documented_tls_commands_work_as_written(tmp_path):
    import shutil
    from dask_procs import ROOT
    if not shutil.which("openssl") or not shutil.which("dask") or not shutil.which("nwmr-cosim"):
        pytest.skip("needs the openssl, dask and nwmr-cosim commands")
    cmds = _doc_commands()
    assert [c.split()[0] for c in cmds] == ["openssl", "printf", "for", "chmod", "dask", "dask",
                                            "nwmr-cosim"]
    port, http = _free_port(), _free_port()
    env = env_with()

    def local(c):       # the documented host and ports -> free ones on 127.0.0.1
        return (c.replace("SCHEDULER:8786", f"127.0.0.1:{port}").replace("--port 8786", f"--port {port}")
                .replace("127.0.0.1:8787", f"127.0.0.1:{http}")
                .replace("examples/sweep.toml", str(ROOT / "examples" / "sweep.toml"))
                .replace("--samples 20", "--samples 2"))
    with Procs(tmp_path) as procs:
        for c in cmds:
            c = local(c)
            if c.startswith("dask "):
                p = subprocess.Popen(["bash", "-c", "exec " + c], cwd=tmp_path, env=env,
                                     stdout=open(tmp_path / "dask.log", "a"),
                                     stderr=subprocess.STDOUT, start_new_session=True)
                p.log_path = tmp_path / "dask.log"
                procs.procs.append(p)
                if "scheduler" in c:                 # the worker needs it listening
                    deadline = time.monotonic() + 60
                    while time.monotonic() < deadline:
                        try:
                            socket.create_connection(("127.0.0.1", port), timeout=1).close()
                            break
                        except OSError:
                            time.sleep(0.2)
                continue
            r = subprocess.run(["bash", "-c", c], cwd=tmp_path, env=env, capture_output=True,
                               text=True, timeout=300)
            assert r.returncode == 0, (c, r.stderr[-3000:], (tmp_path / "dask.log").read_text()
                                       if (tmp_path / "dask.log").exists() else "")
    rows = read_results(tmp_path / "out" / "sweep" / "results.csv")[0]
    assert len(rows) == 8 and {r["status"] for r in rows} == {"ok"}
    assert f"on dask scheduler tls://127.0.0.1:{port}" in r.stderr
