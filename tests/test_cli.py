"""The command line: every command answers a bad output folder with one line and exit code 2."""

import pytest

from cotransport.cli import main

# /proc admits no new folder; a file is no folder.
COMMANDS = [
    ["run", "--no-html"],
    ["study", "--trials", "1"],
    ["campaign"],
    ["calibrate"],
    ["sweep", "--x", "controller.p=0.4,0.5", "--y", "controller.arbiter.delta_thr=20,30"],
    ["paper", "--trials", "1"],
]


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: c[0])
@pytest.mark.parametrize("where", ["unwritable", "a file"])
def test_a_bad_output_folder_is_one_line_and_exit_code_2(command, where, tmp_path, capsys):
    if where == "a file":
        out = tmp_path / "taken"
        out.write_text("")
    else:
        out = "/proc/cotransport-test/out"
    assert main([*command, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--out {out}" in err and "Traceback" not in err, err


@pytest.mark.parametrize("out", ["/proc/cotransport-test/bench.json", "{folder}"])
def test_the_bench_answers_a_bad_output_file_the_same_way(out, tmp_path, capsys):
    out = out.format(folder=tmp_path)
    assert main(["bench", "sim", "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--out {out}" in err, err


def test_output_cut_short_by_its_reader_is_no_traceback():
    """``cotransport check ... | true``: the reader leaves before anything is
    written (as ``| head`` may); the command ends quietly (it was a
    BrokenPipeError traceback, every time with ``| true``)."""
    import subprocess
    import sys
    result = subprocess.run(f"{sys.executable} -m cotransport.cli check default | true", shell=True,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0 and "Traceback" not in result.stderr and "Error" not in result.stderr, result.stderr


def test_a_fresh_install_is_told_the_kernels_compile_once(tmp_path):
    import io
    from cotransport.cli import say_if_compiling
    told = io.StringIO()
    assert say_if_compiling(told, cache_dir=str(tmp_path)) and "compiles the kernels once" in told.getvalue()
    (tmp_path / "kernels.step-1.py311.nbi").write_bytes(b"")
    quiet = io.StringIO()
    assert not say_if_compiling(quiet, cache_dir=str(tmp_path)) and quiet.getvalue() == ""
