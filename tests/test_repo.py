"""The project's own promises: the README's commands are what CI runs and what users get."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Two commands", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```sh\n(.*?)\n```", section, re.S)


def test_readme_opens_with_two_commands_and_ci_runs_the_test_one():
    main, tests = readme_commands()
    assert main.strip().endswith("vorcal demo")
    assert tests.strip() in (ROOT / ".ci" / "run").read_text().splitlines()


def test_every_command_has_help():
    from vorcal_link.cli import COMMANDS

    out = subprocess.run([sys.executable, "-m", "vorcal_link.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for name in COMMANDS:
        r = subprocess.run([sys.executable, "-m", "vorcal_link.cli", name, "--help"], capture_output=True, text=True)
        assert r.returncode == 0 and "usage: vorcal " + name in r.stdout, name
        assert name in out.stdout


def test_top_level_help_lists_every_command_without_importing_it():
    """`vorcal --help` must start instantly: no command module, no numpy, scipy or matplotlib."""
    from vorcal_link import cli

    for name in cli.COMMANDS:
        assert cli.SUMMARIES.get(name) == cli._module(name).HELP, name
    code = ("import sys, contextlib, io; from vorcal_link import cli\n"
            "with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()): cli.main(['--help'])\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'scipy', 'matplotlib', 'filterpy',"
            " 'textual', 'pymavlink', 'sim') or m.startswith('vorcal_link.commands.')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_bad_usage_exits_2():
    r = subprocess.run([sys.executable, "-m", "vorcal_link.cli", "covariance", "--nosuch"], capture_output=True,
                       text=True)
    assert r.returncode == 2


def test_core_never_imports_the_ui_or_the_simulator():
    """Only the command modules may import sim/ or tui/ (lazily, inside a function)."""
    offenders = []
    for path in (ROOT / "vorcal_link").rglob("*.py"):
        if "commands" in path.parts:
            continue
        for line in path.read_text().splitlines():
            if re.match(r"\s*(from|import)\s+(sim|tui)\b", line):
                offenders.append(f"{path.relative_to(ROOT)}: {line.strip()}")
    assert not offenders, offenders
