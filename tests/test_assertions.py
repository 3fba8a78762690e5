"""No assertion in the suite that cannot fail: ``assert [...]``, ``assert (x, "message")``, a generator, a
comprehension, an f-string or a non-empty constant is always true (tests/test_shards.py once asserted a list
and so never checked the sweep's D / RGB / RGB-D order); nor ``assert x == x`` or ``assert ... or True``."""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).parent
ALWAYS_TRUE = (ast.List, ast.ListComp, ast.GeneratorExp, ast.Tuple, ast.Set, ast.SetComp, ast.Dict, ast.DictComp,
               ast.JoinedStr, ast.Lambda)


def vacuous_assertions(source: str) -> list[tuple[int, str]]:
    """``(line, why)`` of every ``assert`` in ``source`` whose test is true whatever the code under test does."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Assert):
            continue
        test = node.test
        if isinstance(test, ALWAYS_TRUE) or (isinstance(test, ast.Constant) and test.value):
            found.append((node.lineno, f"asserts a {type(test).__name__}, which is always true"))
        elif isinstance(test, ast.BoolOp) and isinstance(test.op, ast.Or) and any(
                isinstance(v, ast.Constant) and v.value for v in test.values):
            found.append((node.lineno, "or-ed with a true constant"))
        elif (isinstance(test, ast.Compare) and len(test.ops) == 1
              and isinstance(test.ops[0], ast.Eq | ast.Is | ast.GtE | ast.LtE)
              and ast.dump(test.left) == ast.dump(test.comparators[0])):
            found.append((node.lineno, "compares an expression with itself"))
    return found


def test_the_checker_finds_each_kind():
    source = "\n".join(["assert [x for x in y]", "assert (a == b, 'message')", "assert (v for v in w)",
                        "assert f'{a}'", "assert 'text'", "assert a or True", "assert a == a",
                        "assert a == b", "assert not a", "assert all(v for v in w)", "assert x in [1, 2]"])
    assert [line for line, _ in vacuous_assertions(source)] == [1, 2, 3, 4, 5, 6, 7]


def test_no_test_file_asserts_what_cannot_fail():
    found = [f"{path.name}:{line}: {why}" for path in sorted(TESTS.rglob("*.py"))
             for line, why in vacuous_assertions(path.read_text())]
    assert not found, "assertions that cannot fail: " + "; ".join(found)
