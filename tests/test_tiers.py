"""CI's pytest commands (.ci/run) run every test exactly once.

The fast tier is the README's command ``python -m pytest -m "not slow"``; the second CI command
runs the rest (``-m "slow or e2e"``). tests/conftest.py records the markers of every collected test
before ``-m`` deselects any, so these checks see the whole suite whenever pytest collects it all
(as both CI commands do)."""

from __future__ import annotations

import re
from pathlib import Path

from _pytest.mark.expression import Expression  # the parser behind pytest's own -m

from conftest import TIER_MARKS

ROOT = Path(__file__).parent.parent


def _ci_mark_expressions() -> list[str]:
    return re.findall(r'python -m pytest -m "([^"]+)"', (ROOT / ".ci" / "run").read_text())


def test_ci_runs_the_readme_test_command_first_then_the_rest():
    exprs = _ci_mark_expressions()
    assert exprs == ["not slow", "slow or e2e"], exprs
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    quick = re.search(r"## Quick start\s+```bash\n(.*?)```", readme, re.S)
    assert quick, "README has no Quick start block"
    commands = quick.group(1).strip().splitlines()
    assert len(commands) == 2, commands
    test_cmd = commands[1].strip()
    assert test_cmd.startswith('pip install ".[test]" && python -m pytest -m "not slow"'), test_cmd
    ci = [ln.split("  #")[0].strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines()
          if "python -m pytest" in ln and not ln.lstrip().startswith("#")]
    assert ci[0] == test_cmd, (ci[0], test_cmd)  # literally the README's command, first


def test_every_test_is_in_exactly_one_ci_command():
    exprs = [Expression.compile(e) for e in _ci_mark_expressions()]
    assert any("test_tiers.py::" in k for k in TIER_MARKS)  # the record holds this session's tests
    counts = {0: [], 1: [], 2: []}
    for nodeid, marks in TIER_MARKS.items():
        n = sum(e.evaluate(lambda name, /, **kw: name in marks) for e in exprs)
        counts[min(n, 2)].append(nodeid)
    assert not counts[0], f"run by no CI command: {counts[0][:5]}"
    assert not counts[2], f"run twice in CI: {counts[2][:5]}"


def test_e2e_tests_are_also_slow():
    """An e2e test outside the slow tier would run in both CI commands (conftest adds the mark)."""
    e2e = {k: m for k, m in TIER_MARKS.items() if "e2e" in m}
    assert all("slow" in m for m in e2e.values())
    if len(TIER_MARKS) > 300:  # the whole suite was collected: both tiers hold tests
        assert e2e and any("slow" not in m for m in TIER_MARKS.values())
