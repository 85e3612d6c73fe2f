"""Quiet output: our own lines on the terminal, the libraries' in a log file."""

import os
import re
import subprocess
import sys
import textwrap

import pytest

#: every line capture may print on stderr: its progress bars and its own messages
OUR_STDERR = (
    r"\s*[a-z_ ]+:\s+\d+%\|.*",  # a tqdm stage bar, at any refresh
    r"captured \d+ frames of \S+ in [\d.]+ s .*",
    r"body (fitted to the clip|kept as given).*",
    r"warning: .*",
    r"resumed: .*",
    r"note: .*",
    r"review: .*",
)


def _lines(text: str) -> list[str]:
    return [line for line in re.split(r"[\r\n]+", text) if line.strip()]


def test_the_libraries_output_goes_to_the_log_and_ours_to_the_terminal(tmp_path):
    script = textwrap.dedent(
        f"""
        import os, subprocess, sys, warnings
        from challencap_blender.core.util.console import quiet_console, say, terminal
        from challencap_blender.core.util.progress import TerminalProgress
        with quiet_console({str(tmp_path / "run.log")!r}):
            print("a library's print")
            print("a library's error line", file=sys.stderr)
            warnings.warn("a library's warning")
            os.write(1, b"C code on stdout\\n")
            os.write(2, b"C code on stderr\\n")
            subprocess.run([sys.executable, "-c", "print('a child process')"], check=True)
            say("ours on stderr")
            say("ours on stdout", err=False)
            bar = TerminalProgress()
            bar("detect", 1, 2)
            bar.close()
        print("after the block")
        """
    )
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert _lines(run.stdout) == ["ours on stdout", "after the block"]
    err = _lines(run.stderr)
    assert err[0] == "ours on stderr" and all(re.fullmatch(OUR_STDERR[0], line) for line in err[1:]), err
    log = (tmp_path / "run.log").read_text()
    for foreign in ("a library's print", "a library's error line", "a library's warning", "C code on stdout",
                    "C code on stderr", "a child process"):  # fmt: skip
        assert foreign in log
    assert "ours" not in log and "after the block" not in log


@pytest.mark.slow
def test_the_demo_capture_prints_only_our_lines(demo_run):
    foreign = [line for line in _lines(demo_run.stderr) if not any(re.fullmatch(p, line) for p in OUR_STDERR)]
    assert not foreign, foreign
    assert any(line.startswith("captured ") for line in _lines(demo_run.stderr))
    written = _lines(demo_run.stdout)
    assert written and all(re.fullmatch(r"  \S+", line) for line in written), written
    assert (demo_run.out / "challencap.log").is_file()  # the libraries' output, kept beside the capture


def test_a_bad_input_says_one_line_and_leaves_no_log_in_the_folder(tmp_path):
    out = tmp_path / "out"
    run = subprocess.run(
        [sys.executable, "-m", "challencap_blender", "capture", str(tmp_path / "missing.mp4"), "--out", str(out)],
        capture_output=True, text=True, timeout=300, env={**os.environ, "CHALLENCAP_CACHE": str(tmp_path)},
    )  # fmt: skip
    assert run.returncode == 2
    assert _lines(run.stderr) == [line for line in _lines(run.stderr) if line.startswith("error: ")], run.stderr
    assert len(_lines(run.stderr)) == 1
    assert not out.exists()
