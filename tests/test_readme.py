"""The README cannot rot: its commands run here, on tiny inputs, in the order it gives them.

Every fenced ``bash`` block of README.md is run, command by command, in a scratch folder that
sees the repository's ``tests/`` (the committed Halmstad clips) and ``configs/``. Sizes shrink
so that the whole walk takes about a minute (``tiny``): 80 frames per flight, one epoch at
64 px, batch 4. A ``bash no-run`` block holds what cannot run here (``make`` itself, a GPU run,
``torchrun``, commands on the drone): each of its ``vswarm`` commands is parsed with ``--help``
appended, so an option that no longer exists still fails here.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from typer.testing import CliRunner

from vswarm_train import cli
from vswarm_train.demo import summarize, summary_lines

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
BLOCK = re.compile(r"^```bash([^\n]*)\n(.*?)^```", re.M | re.S)
# Value of each option in the test, whatever the README says: a walk of about a minute.
TINY = {"--frames": "80", "--epochs": "1", "--batch": "4"}
TINY_TRAIN = {"--img": "64"}
# What a one-epoch detector cannot do, and says so: find the drone to localise it.
TINY_FAILURES = {"localize": "no detection matches the drone in any frame"}
# Programs of no-run blocks that are not ours: run on the drone, or `make` itself (CI runs it).
OTHER_PROGRAMS = {"make", "roslaunch", "rosparam", "rosrun", "trtexec"}


def readme_commands(text: str) -> list[tuple[list[str], bool]]:
    """(argv, run) for every command of every ``bash`` block: continuation lines joined,
    comments dropped; ``run`` is False in ``bash no-run`` blocks."""
    out = []
    for flags, body in BLOCK.findall(text):
        run = "no-run" not in flags.split()
        joined = re.sub(r"\\\n\s*", " ", body)
        for line in joined.splitlines():
            line = line.split(" #")[0].strip()
            if line and not line.startswith("#"):
                out.append((shlex.split(line), run))
    return out


def tiny(argv: list[str]) -> list[str]:
    """``argv`` with the sizes of ``TINY`` (and, for train, ``TINY_TRAIN``)."""
    sizes = TINY | (TINY_TRAIN if argv[1:2] == ["train"] else {})
    out = list(argv)
    for k, arg in enumerate(out[:-1]):
        if arg in sizes:
            out[k + 1] = sizes[arg]
    return out


def vswarm_args(argv: list[str]) -> list[str] | None:
    """The arguments our CLI gets from ``argv`` (``vswarm ...`` or ``torchrun ... -m
    vswarm_train ...``); None for another program."""
    if argv[0] == "vswarm":
        return argv[1:]
    if argv[0] == "torchrun":
        return argv[argv.index("vswarm_train") + 1 :]
    assert argv[0] in OTHER_PROGRAMS, f"README runs {argv[0]!r}: mark how the test treats it"
    return None


def test_readme_blocks_are_found():
    """The parser finds the walk (so the test below cannot pass on nothing): synth first,
    export later, and the no-run blocks' GPU and drone commands."""
    commands = readme_commands(README.read_text())
    run = [argv for argv, r in commands if r]
    assert len(run) >= 12 and run[0][:2] == ["vswarm", "synth"]
    assert any(argv[:2] == ["vswarm", "export"] for argv in run)
    programs = {argv[0] for argv, r in commands if not r}
    assert {"make", "torchrun", "vswarm", "rosparam"} <= programs
    assert tiny(["vswarm", "train", "--img", "320", "--epochs", "6"]) == [
        "vswarm",
        "train",
        "--img",
        "64",
        "--epochs",
        "1",
    ]


def test_readme_walk_runs(tmp_path, monkeypatch):
    """Run every command of the README in order; each exits 0, but for ``TINY_FAILURES``,
    which must fail with their reason. No-run commands parse."""
    (tmp_path / "tests").symlink_to(ROOT / "tests")
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    ran = 0
    for argv, run in readme_commands(README.read_text()):
        args = vswarm_args(argv)
        if args is None:
            continue
        if not run:
            result = runner.invoke(cli.app, [*args, "--help"])
            assert result.exit_code == 0, f"{shlex.join(argv)}: {result.output}"
            continue
        args = tiny(["vswarm", *args])[1:]
        result = runner.invoke(cli.app, args, env={"COLUMNS": "200"})
        expected = TINY_FAILURES.get(args[0])
        if expected:
            assert result.exit_code == 1 and expected in result.output, result.output
        else:
            assert result.exit_code == 0, f"{shlex.join(args)}:\n{result.output}"
        ran += 1
    assert ran >= 12
    assert (tmp_path / "runs" / "export" / "first" / "object_detection_node.yaml").exists()
    assert (tmp_path / "data" / "size-map.yaml").exists()
    # The walk has the demo's layout: make demo's summary reads it (vswarm_train/demo.py).
    summary = summarize(Path("data"), "flight_004", Path("runs"), "first")
    assert summary.flights == 5 and summary.labels.matched > 0
    lines = summary_lines(summary, "flight_004")
    assert lines[2].startswith("AP@0.5: ") and lines[3].startswith("recall@conf0.5: ")


@pytest.mark.parametrize(
    ("line", "argv"),
    [
        ("vswarm a \\\n    --b c   # note", ["vswarm", "a", "--b", "c"]),
        ("# only a comment", None),
    ],
)
def test_commands_are_joined_and_stripped(line, argv):
    commands = readme_commands(f"```bash\n{line}\n```\n")
    assert (commands[0][0] if commands else None) == argv
