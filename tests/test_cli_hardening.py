"""Hardening of the ``kilo-env`` command line: signals stop the worker pool and exit with one
line; bad outputs, sizes and config files fail before any work with one line naming them;
one flag vocabulary across commands (old spellings kept, hidden)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from kilo_env.cli import (
    MAX_EPISODES,
    MAX_ROBOTS,
    Interrupted,
    build_parser,
    main,
    run_command,
)

REPO = Path(__file__).resolve().parents[1]
SLOW = ["--max-cycles", "100000", "--frame-every", "1000"]
"""Episodes that would take minutes: an error must come before the work."""


def _fails_fast(argv, capsys, code: int = 2, within_s: float = 20.0) -> str:
    """``main(argv)`` exits with ``code`` and one line on stderr, before any work."""
    t0 = time.perf_counter()
    with pytest.raises(SystemExit) as exc:
        main(argv)
    elapsed = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert exc.value.code == code, err
    assert "Traceback" not in err
    lines = [line for line in err.split("\n") if line.strip()]
    if lines[0].startswith("usage: "):  # argparse: its usage, then one error line
        lines = [line for line in lines if not line.startswith(" ")][1:]
    assert len(lines) == 1, err
    assert elapsed < within_s, f"failed only after {elapsed:.0f} s: after the work"
    return lines[0]


# --------------------------------------------------------------------- 3. signals


def _descendants(pid: int) -> set[int]:
    """Every live descendant of ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z":
            children.setdefault(int(fields[1]), []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc")
@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated"),
                                              (signal.SIGINT, 130, "interrupted")])
def test_a_signal_stops_the_worker_pool_and_exits_with_one_line(tmp_path, sig, code, word):
    argv = [sys.executable, "-m", "kilo_env", "evaluate", "--policy", "paper", "--robots",
            "30", "--max-cycles", "50000", "--episodes", "4", "--workers", "2",
            "--out", str(tmp_path / "out")]
    # a session of its own: SIGINT goes to the whole group, like Ctrl-C in a terminal
    # SIGINT back to its default in the child: a test run started in the background (nohup,
    # `cmd &`) inherits it ignored, and kilo-env keeps an inherited "ignore", as Python does
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=REPO, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 120
        workers: set[int] = set()
        while time.monotonic() < deadline and proc.poll() is None:
            workers = _descendants(proc.pid)
            busy = [p for p in workers if "multiprocessing" in _cmdline(p)
                    and "resource_tracker" not in _cmdline(p)]
            if len(busy) >= 2:
                break
            time.sleep(0.2)
        assert len(busy) >= 2, "the pool never started"
        time.sleep(3.0)  # the workers import and start their episodes
        workers = _descendants(proc.pid)
        t0 = time.monotonic()
        if sig == signal.SIGINT:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert took < 10, f"took {took:.1f} s to stop"
    assert proc.returncode == code, err
    assert "Traceback" not in err, err
    lines = err.split("\n")
    assert any(line.startswith(f"kilo-env evaluate: {word}") for line in lines), err
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.1)
    left = [p for p in workers if _alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"worker processes left running: {left}"


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return fh.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated"),
                                              (signal.SIGINT, 130, "interrupted")])
def test_run_command_turns_signals_into_one_line(sig, code, word, capsys, request):
    def work():
        os.kill(os.getpid(), sig)
        time.sleep(5)
        return 0

    if signal.getsignal(sig) == signal.SIG_IGN:  # a background test run: as a foreground one
        signal.signal(sig, signal.default_int_handler if sig == signal.SIGINT
                      else signal.SIG_DFL)
        request.addfinalizer(lambda: signal.signal(sig, signal.SIG_IGN))
    before = signal.getsignal(sig)
    t0 = time.perf_counter()
    assert run_command("demo", work) == code
    assert time.perf_counter() - t0 < 4
    assert capsys.readouterr().err.strip() == f"kilo-env demo: {word}"
    assert signal.getsignal(sig) is before, "the old handler was not restored"
    assert issubclass(Interrupted, KeyboardInterrupt)


# --------------------------------------------------------------------- 4. errors: one line


def test_run_command_maps_expected_failures_to_one_line(tmp_path, monkeypatch, capsys):
    def bad_value():
        raise ValueError("--thing must be > 0")

    cases = [
        (bad_value, 2, "kilo-env demo: error: --thing must be > 0"),
        (lambda: open(tmp_path / "missing" / "f.json"), 1,
         f"kilo-env demo: error: No such file or directory: {tmp_path / 'missing' / 'f.json'}"),
        (lambda: np.empty(1 << 62, dtype=np.uint8), 1, "kilo-env demo: error: out of memory"),
        (lambda: None, 0, ""),
    ]
    monkeypatch.setitem(sys.modules, "vmas", None)  # an optional extra not installed

    def needs_vmas():
        import vmas  # noqa: F401

    cases.append((needs_vmas, 1, "kilo-env demo: error: this needs vmas"))
    for fn, code, start in cases:
        assert run_command("demo", fn) == code
        err = capsys.readouterr().err
        assert "Traceback" not in err
        # one line (after a newline that ends any progress bar's line)
        assert (err.strip().startswith(start) and "\n" not in err.strip()) if start else not err
    assert "pip install -e '.[bench]'" in (run_command("demo", needs_vmas),
                                           capsys.readouterr().err)[1]


def test_run_command_keeps_the_traceback_of_a_bug():
    def bug():
        import kilo_env_no_such_module  # noqa: F401  (not an optional extra: a bug)

    with pytest.raises(ImportError):
        run_command("demo", bug)
    with pytest.raises(ZeroDivisionError):
        run_command("demo", lambda: 1 / 0)


def test_an_error_is_never_glued_to_a_progress_bar(capsys):
    from tqdm import tqdm

    def work():
        bar = tqdm(total=10, desc="episodes", file=sys.stderr)
        bar.update(3)
        raise ValueError("boom")

    assert run_command("demo", work) == 2
    lines = capsys.readouterr().err.split("\n")
    assert "kilo-env demo: error: boom" in lines, lines


@pytest.mark.parametrize("argv, message", [
    (["run", "--out", "{file}"], "exists and is not a folder"),
    (["run", "--out", "{file}/sub"], "is a file, not a folder"),
    (["render", "--out", "{dir}/d.gif"], "is a folder, not a file"),
    (["render", "--out", "{file}/x.gif"], "is a file, not a folder"),
    (["evaluate", "--out", "{file}", "--workers", "1"], "exists and is not a folder"),
    (["evaluate", "--out", "{dir}/o", "--cache-dir", "{file}", "--workers", "1"],
     "--cache-dir"),
    (["figures", "--smoke", "--out", "{file}/f"], "is a file, not a folder"),
    (["train", "--out", "{file}", "--no-progress"], "exists and is not a folder"),
    (["compare", "--out", "{file}/c"], "is a file, not a folder"),
])
def test_unwritable_outputs_fail_before_any_work(tmp_path, capsys, argv, message):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    (tmp_path / "d.gif").mkdir()
    argv = [a.format(file=a_file, dir=tmp_path) for a in argv]
    if argv[0] in ("run", "render"):
        argv += SLOW
    elif argv[0] == "evaluate":
        argv += SLOW[:2]
    line = _fails_fast(argv, capsys)
    assert line.startswith(f"kilo-env {argv[0]}: error: ") and message in line, line
    assert a_file.read_text() == "x"


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc")
@pytest.mark.parametrize("command, out", [("run", "/proc/kilo-env-out"),
                                          ("render", "/proc/kilo-env.gif"),
                                          ("evaluate", "/proc/kilo-env-out")])
def test_a_folder_nobody_may_write_fails_before_any_work(capsys, command, out):
    # /proc refuses new files even to root (who ignores permission bits)
    line = _fails_fast([command, "--out", out, *(SLOW if command != "evaluate" else SLOW[:2])],
                       capsys)
    assert "cannot write in /proc" in line, line


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permission bits")
def test_a_read_only_folder_fails_before_any_work(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        line = _fails_fast(["run", "--out", str(ro), *SLOW], capsys)
    finally:
        ro.chmod(0o755)
    assert "cannot write in" in line


def test_a_pipe_or_device_is_never_replaced(tmp_path, capsys):
    fifo = tmp_path / "video.gif"
    os.mkfifo(fifo)
    line = _fails_fast(["render", "--out", str(fifo), *SLOW], capsys)
    assert "not a regular file" in line


@pytest.mark.parametrize("argv, message", [
    (["run", "--robots", "100000000"], f"at most {MAX_ROBOTS} robots"),
    (["evaluate", "--robots", "100000000"], f"at most {MAX_ROBOTS} robots"),
    (["evaluate", "--episodes", "1000000000"], f"at most {MAX_EPISODES} episodes"),
    (["evaluate", "--workers", "100000"], "at most"),
    (["run", "--max-cycles", "100000000", "--frame-every", "1"], "--frame-every"),
    (["evaluate", "--episodes", "100000", "--max-cycles", "100000"], "--record-every"),
    (["train", "--robots", "100000000", "--out", "{tmp}/t"], f"at most {MAX_ROBOTS}"),
    (["compare", "--robots", "100000000", "--out", "{tmp}/c"], f"at most {MAX_ROBOTS}"),
])
def test_sizes_the_machine_cannot_hold_are_refused_at_once(tmp_path, capsys, argv, message):
    argv = [a.format(tmp=tmp_path) for a in argv] + (
        [] if "--out" in argv else ["--out", str(tmp_path / "o")])
    line = _fails_fast(argv, capsys, within_s=15)
    assert message in line, line
    assert f"at most {MAX_ROBOTS}" in build_parser()._subparsers._group_actions[0].choices[
        "run"].format_help()


@pytest.mark.parametrize("name, text, message", [
    ("bad.json", '{"total_steps": ', "JSON"),
    ("bad.toml", "a = [", "TOML"),
    ("list.json", "[1, 2]", ""),
    ("keys.json", '{"no_such_key": 1}', "no_such_key"),
    ("binary.json", b"\xff\xfe\x00", ""),
    ("missing.json", None, "no such file"),
])
def test_a_bad_config_file_is_named_in_the_error(tmp_path, capsys, name, text, message):
    path = tmp_path / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    elif text is not None:
        path.write_text(text)
    line = _fails_fast(["train", "--config", str(path), "--out", str(tmp_path / "run"),
                        "--no-progress"], capsys)
    assert line.startswith(f"kilo-env train: error: --config {path}: "), line
    assert line.count(str(path)) == 1 and message in line, line
    assert not (tmp_path / "run").exists()


# --------------------------------------------------------------------- 5. one vocabulary


def _help(command: str) -> str:
    return build_parser()._subparsers._group_actions[0].choices[command].format_help()


def test_one_flag_vocabulary_across_commands():
    for command in ("run", "render", "evaluate", "compare"):
        text = _help(command)
        assert "--max-cycles" in text, command
        assert "--steps" not in text, f"{command} still shows --steps"
    for command in ("run", "render", "evaluate", "figures", "train", "compare"):
        assert "--no-progress" in _help(command), command


def test_old_flag_spellings_still_work(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", "--robots", "6", "--steps", "4", "--frame-every", "2", "--policy",
                 "random", "--no-progress", "--out", str(out)]) == 0
    assert "4 steps of 6 robots" in capsys.readouterr().out
    parser = build_parser()
    assert parser.parse_args(["run", "--steps", "7"]).max_cycles == 7
    assert parser.parse_args(["run", "--max-cycles", "7"]).max_cycles == 7
    assert parser.parse_args(["run"]).max_cycles == 1000
    assert parser.parse_args(["evaluate", "--steps", "9"]).max_cycles == 9


def test_every_frame_is_kept_with_frame_every_1(tmp_path):
    from PIL import Image

    out = tmp_path / "e.gif"
    assert main(["render", "--robots", "6", "--max-cycles", "6", "--frame-every", "1",
                 "--policy", "random", "--no-progress", "--out", str(out)]) == 0
    with Image.open(out) as gif:
        assert gif.n_frames == 7


@pytest.mark.parametrize("argv, message", [
    (["evaluate", "--seed", "-1"], "--seed: must be an integer >= 0"),
    (["run", "--seed", "-1"], "--seed: must be an integer >= 0"),
    (["figures", "--smoke", "--seed", "-3"], "--seed: must be an integer >= 0"),
    (["evaluate", "--out", ""], "--out: must not be empty"),
    (["run", "--out", " "], "--out: must not be empty"),
    (["evaluate", "--cache-dir", ""], "--cache-dir: must not be empty"),
])
def test_bad_seeds_and_empty_paths_are_refused_before_any_work(tmp_path, capsys, argv,
                                                                message, monkeypatch):
    monkeypatch.chdir(tmp_path)
    line = _fails_fast(argv + SLOW[:2], capsys)
    assert message in line, line
    assert list(tmp_path.iterdir()) == [], "wrote into the current folder"
