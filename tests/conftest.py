"""Shared pytest configuration: deterministic hypothesis runs."""

from hypothesis import settings

# Derandomized (fixed-seed) property tests, few enough examples to stay fast.
settings.register_profile("ci", derandomize=True, max_examples=50, deadline=None)
settings.load_profile("ci")


_CASE_TESTS = ("test_bad_input[", "test_issue_case[", "test_cli_refuses_with_one_line[")


def pytest_terminal_summary(terminalreporter):
    """Print how many adversarial cases ran (tests/test_adversarial.py), by outcome."""
    counts: dict[str, int] = {}
    for outcome in ("passed", "failed", "xfailed", "xpassed"):
        for rep in terminalreporter.stats.get(outcome, []):
            nodeid = getattr(rep, "nodeid", "")
            if "test_adversarial.py::" in nodeid and nodeid.split("::")[-1].startswith(
                    _CASE_TESTS):
                counts[outcome] = counts.get(outcome, 0) + 1
    if counts:
        detail = ", ".join(f"{n} {k}" for k, n in counts.items())
        terminalreporter.write_line(
            f"adversarial cases: {sum(counts.values())} ({detail}; xfailed: owned by other "
            "issues)")
