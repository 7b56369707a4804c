"""docs/tutorial.md, run as a reader would: every file written, every command run, every output line shown found.

The tutorial's fenced blocks are of four kinds: ``toml`` blocks whose first line is ``# file: NAME`` (written to
NAME), ``console`` blocks of ``$ command`` lines, each followed by the lines of output it shows and
``(exit code N)``; ``python`` blocks (executed), each followed by a ``text`` block of what it prints. The commands
run in order in one empty folder (other commands through bash, this virtualenv first on the PATH). Each shown
line must appear in the command's output (stdout and stderr), in order; ``...`` stands for lines left out, and in
the rows of a run table (header ending ``median us``) the solver's timing, the last number, may differ.
``stlqp`` commands run through ``stlqp.cli.main`` in this process (the entry point of the ``stlqp`` script).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from stlqp.cli import main

TUTORIAL = Path(__file__).resolve().parents[1] / "docs" / "tutorial.md"
FENCE = re.compile(r"^```(\w*)\n(.*?)^```$", re.MULTILINE | re.DOTALL)
EXIT = re.compile(r"^\(exit code (\d+)\)$")


def blocks() -> list[tuple[str, str]]:
    return [(lang, body) for lang, body in FENCE.findall(TUTORIAL.read_text())]


def commands(body: str) -> list[tuple[str, list[str], int]]:
    """``(command, shown output lines, exit code)`` of each ``$`` line of a console block."""
    out: list[tuple[str, list[str], int]] = []
    for chunk in re.split(r"^\$ ", body, flags=re.MULTILINE)[1:]:
        command, *shown = chunk.rstrip("\n").split("\n")
        code = EXIT.match(shown[-1]) if shown else None
        assert code, f"{command!r}: its shown output must end with '(exit code N)'"
        out.append((command, shown[:-1], int(code.group(1))))
    return out


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _same(shown: str, actual: str, timed: bool) -> bool:
    if shown.rstrip() == actual.rstrip():
        return True
    a, b = shown.split(), actual.split()
    return timed and len(a) == len(b) > 1 and a[:-1] == b[:-1] and _is_number(a[-1]) and _is_number(b[-1])


def assert_shown(shown: list[str], output: str, what: str) -> None:
    """Every shown line (but ``...``) is a line of ``output``, in the same order."""
    lines = output.splitlines()
    timed = any(line.rstrip().endswith("median us") for line in lines)
    at = 0
    for line in shown:
        if line.strip() == "...":
            continue
        for i in range(at, len(lines)):
            if _same(line, lines[i], timed):
                at = i + 1
                break
        else:
            raise AssertionError(f"{what}: the tutorial shows\n  {line}\nwhich is not in the output:\n{output}")


def run_command(command: str, folder: Path, env: dict[str, str]) -> tuple[int, str]:
    """``stlqp ...`` through ``stlqp.cli.main`` in this process (what the ``stlqp`` script calls, without
    importing NumPy and SciPy again for every command), anything else through bash; ``(exit code, output)``."""
    words = shlex.split(command)
    if words[0] != "stlqp" or any(c in command for c in "|><;&"):
        done = subprocess.run(["bash", "-c", command], cwd=folder, env=env, capture_output=True, text=True, timeout=300)
        return done.returncode, done.stdout + done.stderr
    printed = io.StringIO()
    cwd = Path.cwd()
    os.chdir(folder)
    try:
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
            code = main(words[1:])
    finally:
        os.chdir(cwd)
    return code, printed.getvalue()


def test_the_tutorial_has_only_blocks_this_test_runs():
    kinds = [lang for lang, _ in blocks()]
    assert set(kinds) <= {"toml", "console", "python", "text"}, kinds
    for (lang, body), (next_lang, _) in zip(blocks(), blocks()[1:] + [("", "")]):
        if lang == "toml":
            assert body.startswith("# file: "), body[:40]
        if lang == "python":
            assert next_lang == "text", "a python block is followed by the text it prints"
    assert kinds.count("console") >= 6


def test_every_command_of_the_tutorial(tmp_path):
    pytest.importorskip("distributed")  # the sweep of step 6
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    env.pop("STLQP_TRACEBACK", None)
    ran = 0
    items = blocks()
    for index, (lang, body) in enumerate(items):
        if lang == "toml":
            name = body.splitlines()[0].removeprefix("# file: ").strip()
            (tmp_path / name).write_text(body)
        elif lang == "console":
            for command, shown, code in commands(body):
                returncode, output = run_command(command, tmp_path, env)
                assert returncode == code, f"$ {command}: exit {returncode}, expected {code}\n{output}"
                assert "Traceback" not in output
                assert_shown(shown, output, f"$ {command}")
                ran += 1
        elif lang == "python":
            printed = io.StringIO()
            cwd = Path.cwd()
            os.chdir(tmp_path)
            try:
                with contextlib.redirect_stdout(printed):
                    exec(compile(body, f"{TUTORIAL.name} block {index}", "exec"), {})
            finally:
                os.chdir(cwd)
            assert_shown(items[index + 1][1].splitlines(), printed.getvalue(), f"python block {index}")
            ran += 1
    assert ran >= 8
    # the files the tutorial says were written
    for path in ("out/first/trajectories.png", "out/first/signals.png", "out/first-sweep/robustness_hist.png"):
        assert (tmp_path / path).stat().st_size > 10_000, path
