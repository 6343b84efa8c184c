"""review328: every test moved to the slow tier names a keeper that runs in the default run (session 34).

Session 34 moved the default run's most expensive cases to the ``slow`` tier (``bash run.sh test -m slow``), each
under a comment ``# slow tier (session 34): the default run keeps <property> in <file>::<test>``. A keeper that
does not exist (a typo, a test renamed later) or is itself in the slow tier would leave the property unchecked by
the default run without anyone seeing it. This reads the test files' text and syntax trees only (no test is run):
every ``file::test`` a slow-tier comment names (``::test`` for the comment's own file, or a bare ``test`` name of
it) must be a test function of that file, and not one marked slow as a whole; every such comment must name a
keeper, or a case of its own test kept in the default run (``in [id]``, ``here``, ``this test``).
"""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
#: the comment's head, of any session that moved tests (34, 35, ...)
HEAD = re.compile(r"# slow tier \(session \d+\)")
REF = re.compile(r"((?:tests/)?[\w/]*test_\w+(?:\.py)?)?::(test_\w+)")
#: a kept parametrisation of the test under the comment: "in [id]"
OWN_CASE = re.compile(r"\bin \[[^\]]+\]")


def _blocks(text: str) -> list[tuple[int, str]]:
    """(line, text) of each comment block that starts with :data:`HEAD` (its following comment lines joined)."""
    lines = text.split("\n")
    out = []
    for i, line in enumerate(lines):
        if HEAD.match(line.strip()):
            block = [line.strip()]
            j = i + 1
            while j < len(lines) and lines[j].strip().startswith("#"):
                block.append(lines[j].strip())
                j += 1
            out.append((i + 1, " ".join(x.lstrip("# ") for x in block)))
    return out


def _module(ref: str) -> Path | None:
    """The test file a reference names: a path under tests/, or a module name found anywhere under it."""
    name = ref.removeprefix("tests/")
    name = name if name.endswith(".py") else name + ".py"
    if (TESTS / name).exists():
        return TESTS / name
    found = sorted(TESTS.rglob(Path(name).name))
    return found[0] if len(found) == 1 else None


def _slow_as_a_whole(fn: ast.FunctionDef) -> bool:
    return any("mark.slow" in ast.unparse(d) and "param" not in ast.unparse(d) for d in fn.decorator_list)


@functools.lru_cache(maxsize=None)  # (session 35: each file parsed once, not once a comment: 3.4 s of 117 cases)
def _functions(path: Path) -> dict[str, ast.FunctionDef]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    fns = {n.name: n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))}
    if any(isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "pytestmark" for t in n.targets)
           and "slow" in ast.unparse(n.value) for n in tree.body):
        return {}  # (a module marked slow as a whole keeps nothing for the default run)
    return fns


BLOCKS = [(p, line, text) for p in sorted(TESTS.rglob("test_*.py"))
          for line, text in _blocks(p.read_text(encoding="utf-8"))]  # (utf-8: run.sh's pytest may run under LANG=C)


def test_the_tier_has_its_comments():
    """The check below sees the comments it is about (a pattern that matched nothing would pass vacuously)."""
    assert len(BLOCKS) >= 20, len(BLOCKS)
    assert sum(bool(REF.search(t)) for _, _, t in BLOCKS) >= 20


@pytest.mark.parametrize("path, line, text", BLOCKS,
                         ids=[f"{p.relative_to(TESTS)}:{line}" for p, line, _ in BLOCKS])
def test_each_slow_tier_comment_names_a_default_run_keeper(path, line, text):
    refs = REF.findall(text)
    own = _functions(path)
    refs += [("", name) for name in re.findall(r"(?<![:\w])(test_\w+)(?![\w.:])", text) if name in own]
    if not refs:
        assert OWN_CASE.search(text) or re.search(r"\bhere\b|\bthis test\b|\bthis file\b", text), (
            f"{path.name}:{line}: a slow-tier comment names no keeper (file::test, or 'here'): {text}")
    for mod, name in refs:
        target = _module(mod) if mod else path
        assert target is not None, f"{path.name}:{line}: no test file {mod!r} (in {text!r})"
        fns = _functions(target)
        assert name in fns, f"{path.name}:{line}: {target.name} has no {name} (in {text!r})"
        assert not _slow_as_a_whole(fns[name]), (
            f"{path.name}:{line}: the keeper {target.name}::{name} is itself in the slow tier")


def test_the_check_sees_a_wrong_keeper(tmp_path):
    """A planted comment naming a missing test and one naming a test marked slow are each caught."""
    (tmp_path / "test_a.py").write_text("import pytest\n\n@pytest.mark.slow\ndef test_s():\n    pass\n\n"
                                        "def test_k():\n    pass\n")
    fns = _functions(tmp_path / "test_a.py")
    assert "test_gone" not in fns and _slow_as_a_whole(fns["test_s"]) and not _slow_as_a_whole(fns["test_k"])
    text = _blocks("# slow tier (session 35): the default run keeps x in\n# test_a::test_k\ndef f(): pass\n")[0][1]
    assert REF.findall(text) == [("test_a", "test_k")]
    assert REF.findall("keeps it in ::test_k") == [("", "test_k")]
    assert OWN_CASE.search("keeps it in [a-b]") and not OWN_CASE.search("keeps it in general")
