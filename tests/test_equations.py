"""docs/equations.md and the code agree on where each of the paper's equations lives.

The page's rows `| (n) | `file` | `symbol` | ... |` say that equation (n) is implemented by
`symbol` in `file`; the test checks that the file exists, the symbol exists in it, and that the
symbol's source (its body, docstring and comments) carries the tag "(n)". Conversely, every tag
"(n)" (1 <= n <= 61) in the comments and docstrings of the files that hold equations must have a
row for that file, and every equation number 1..61 must be on the page (as a row, or as a row
`| (n) | — | ...` of an equation deliberately not implemented, with why).
"""

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "equations.md"
TAG = re.compile(r"\((\d{1,2})\)")
N_EQUATIONS = 61
EQUATION_FILES = sorted(
    [p.relative_to(ROOT).as_posix() for p in (ROOT / "nwmr_cosim" / "controllers").glob("*.py")]
    + [p.relative_to(ROOT).as_posix() for p in (ROOT / "nwmr_cosim" / "analysis").glob("*.py")]
    + ["nwmr_cosim/laws/tracking.py", "nwmr_cosim/laws/trajectories.py", "nwmr_cosim/laws/disturbance.py",
       "nwmr_cosim/core/ops.py", "nwmr_cosim/laws/metrics.py", "fmu_build/c/nwmr_model.c", "models/NWMR.mo"])
MODULE = "(module)"


def _tags(text):
    return {int(n) for n in TAG.findall(text) if 1 <= int(n) <= N_EQUATIONS}


def commentary(path, source):
    """The comments and docstrings of one file (Python), or its comments (C, Modelica)."""
    if path.endswith(".py"):
        parts = [t.string for t in tokenize.generate_tokens(io.StringIO(source).readline)
                 if t.type == tokenize.COMMENT]
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
                parts.append(ast.get_docstring(node, clean=False) or "")
        return "\n".join(parts)
    return "\n".join(re.findall(r"//[^\n]*|/\*.*?\*/", source, re.S))


def symbol_source(path, source, symbol):
    """Source text of `symbol` in a file, or None when the file has no such symbol.

    Python: a function, a class or `Class.method` (its whole text: body, docstring, comments);
    (module) is the module docstring. C: a function definition from its signature to its
    closing brace; (module) the leading comment. Modelica: `model|block|function|package Name`
    to `end Name;`.
    """
    if path.endswith(".py"):
        tree = ast.parse(source)
        if symbol == MODULE:
            return ast.get_docstring(tree, clean=False)
        scope = tree.body
        node = None
        for part in symbol.split("."):
            node = next((n for n in scope if isinstance(n, (ast.ClassDef, ast.FunctionDef))
                         and n.name == part), None)
            if node is None:
                return None
            scope = node.body
        return ast.get_source_segment(source, node)
    if path.endswith(".c"):
        if symbol == MODULE:
            m = re.match(r"\s*/\*.*?\*/", source, re.S)
            return m.group(0) if m else None
        m = re.search(rf"^[\w \t\*]*\b{re.escape(symbol)}\([^;{{]*\)\s*\{{.*?^\}}", source, re.S | re.M)
        return m.group(0) if m else None
    m = re.search(rf"^\s*(model|block|function|package)\s+{re.escape(symbol)}\b.*?^\s*end\s+"
                  rf"{re.escape(symbol)};", source, re.S | re.M)
    return m.group(0) if m else None


def page_rows(text):
    """([(n, file, symbol)] of implemented rows, {n} of every equation the page names)."""
    rows = [(int(n), f, s) for n, f, s in
            re.findall(r"^\|\s*\((\d+)\)\s*\|\s*`([^`]+)`\s*\|\s*`([^`]+)`\s*\|", text, re.M)]
    named = {int(n) for n in re.findall(r"^\|\s*\((\d+)\)\s*\|", text, re.M)}
    return rows, named


def row_problems(rows, read):
    """Rows whose file, symbol or tag is missing; read(path) -> source or None."""
    out = []
    for n, path, symbol in rows:
        source = read(path)
        if source is None:
            out.append(f"({n}) {path}: no such file")
            continue
        body = symbol_source(path, source, symbol)
        if body is None:
            out.append(f"({n}) {path}: no symbol {symbol}")
        elif n not in _tags(body):
            out.append(f"({n}) {path} {symbol}: the tag ({n}) is not in its source")
    return out


def code_problems(rows, files, read):
    """Tags in a file's comments/docstrings with no row of the page for that file."""
    on_page = {(f, n) for n, f, _ in rows}
    return sorted(f"({n}) in {f} is not on docs/equations.md for that file"
                  for f in files for n in _tags(commentary(f, read(f))) if (f, n) not in on_page)


def _read(path):
    p = ROOT / path
    return p.read_text(encoding="utf-8") if p.is_file() else None


def test_every_row_names_a_symbol_carrying_its_tag():
    rows, _ = page_rows(PAGE.read_text(encoding="utf-8"))
    assert rows, "docs/equations.md has no rows '| (n) | `file` | `symbol` | ... |'"
    assert row_problems(rows, _read) == []


def test_every_tag_in_the_code_is_on_the_page():
    rows, _ = page_rows(PAGE.read_text(encoding="utf-8"))
    assert code_problems(rows, EQUATION_FILES, _read) == []


def test_every_equation_of_the_paper_is_on_the_page():
    _, named = page_rows(PAGE.read_text(encoding="utf-8"))
    assert sorted(set(range(1, N_EQUATIONS + 1)) - named) == []


@pytest.mark.slow
def test_the_checks_can_fail():
    rows, _ = page_rows(PAGE.read_text(encoding="utf-8"))
    path = "nwmr_cosim/laws/tracking.py"
    n, _, symbol = next(r for r in rows if r[1] == path and r[2] != MODULE)
    original = _read(path)
    body = symbol_source(path, original, symbol)
    # a tag removed from the symbol: the page's row is reported
    stripped = original.replace(body, body.replace(f"({n})", f"[{n}]"))
    assert any(p.startswith(f"({n}) {path} {symbol}")
               for p in row_problems(rows, lambda f: stripped if f == path else _read(f)))
    # a row naming a symbol that does not exist
    assert row_problems([(n, path, "no_such_function")], _read) == [
        f"({n}) {path}: no symbol no_such_function"]
    # a new tag in a comment without a row on the page
    extra = original + "\n# the Lyapunov function (43)\n"
    assert code_problems(rows, [path], lambda f: extra) == [
        f"(43) in {path} is not on docs/equations.md for that file"]
    # C and Modelica symbols are found (and a missing one is not)
    c, mo = "fmu_build/c/nwmr_model.c", "models/NWMR.mo"
    assert "(4)" in symbol_source(c, _read(c), "model_evaluate")
    assert symbol_source(c, _read(c), "model_nothing") is None
    assert "der(x)" in symbol_source(mo, _read(mo), "Plant")
