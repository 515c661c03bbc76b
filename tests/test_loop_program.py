"""The host loop program NAME_loop (templates/loop.c.j2 over hal_host.c.j2) against crafted input:
one line a sample with exactly 2 NQ + NC numbers, every error one line on stderr and exit 2, a
controller fault exit 1, a clean end exit 0 (README, "The host loop program")."""
from __future__ import annotations

import subprocess

import pytest

from harness.compiled.build import cached_build
from harness.compiled.generate import example_dir

GOOD = "0.5 -1.0 -0.6 0 0 0 10\n"        # planar3: q (3), dq (3), force (1), on the line


@pytest.fixture(scope="module")
def loop(tmp_path_factory) -> str:
    cache = tmp_path_factory.getbasetemp().parent / "ahc-builds"
    src = example_dir("planar3_line_ne", tmp_path_factory.mktemp("gen"))
    return str(cached_build(src, cache).loop)


def run(loop, *args, input: str | bytes = "", **kw):
    data = input.encode() if isinstance(input, str) else input
    res = subprocess.run([loop, *map(str, args)], input=data, capture_output=True, timeout=60,
                         **kw)
    return res.returncode, res.stdout.decode(), res.stderr.decode()


def error_line(code, err, *words):
    assert code == 2, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("planar3_line_ne_loop: error: "), err
    for w in words:
        assert w in lines[0], (w, err)


def test_good_lines_give_one_line_each(loop):
    code, out, err = run(loop, input=GOOD * 3)
    assert code == 0 and err == ""
    rows = [r.split() for r in out.splitlines()]
    assert len(rows) == 3 and all(len(r) == 4 and r[-1] == "0" for r in rows)
    # a blank-padded line, CRLF, and a long (but valid) spelling of 0.5 are the same sample
    long_half = "0.5" + "0" * 80
    code, out2, _ = run(loop, input=f"  {long_half} -1.0 -0.6 0 0 0 10 \r\n")
    assert code == 0 and out2.splitlines()[0] == out.splitlines()[0]


@pytest.mark.parametrize("text, words, done", [
    ("0.5 -1.0 -0.6 0 0 0\n" + GOOD, ("line 1", "6 numbers", "expected 7"), 0),   # no force
    (GOOD + "0.5 -1.0 -0.6 0 0 0 10 3\n", ("line 2", "more than"), 1),
    (GOOD + "\n", ("line 2", "0 numbers"), 1),
    ("0.5 -1.0 -0.6 0 0 0 1O\n", ("line 1", "number 7 is not a number"), 0),
    ("0.5 -1.0 -0.6 0 0 0 " + "1" * 400 + "x\n", ("line 1", "longer than"), 0),
    (GOOD + GOOD.strip(), ("line 2", "no newline"), 1),
])
def test_malformed_lines(loop, text, words, done):
    """done: the ticks before the bad line, each answered with one line."""
    code, out, err = run(loop, input=text)
    error_line(code, err, *words)
    assert len(out.splitlines()) == done


def test_nul_byte(loop):
    code, out, err = run(loop, input=GOOD.encode() + b"0.5 \x00-1.0 -0.6 0 0 0 10\n")
    error_line(code, err, "line 2", "NUL")
    assert len(out.splitlines()) == 1


@pytest.mark.parametrize("args, words", [
    (("-n", "abc"), ("-n", "abc")), (("-n", "-3"), ("-n", "-3")), (("-n", ""), ("-n",)),
    (("-n", "99999999999999999999999"), ("-n",)), (("-n",), ("missing", "-n")),
    (("-i",), ("missing", "-i")), (("-x",), ("unknown option -x",)),
    (("-o", "/nonexistent/out.txt"), ("cannot open /nonexistent/out.txt",)),
    (("-i", "/nonexistent/in.txt"), ("cannot open /nonexistent/in.txt",)),
])
def test_bad_options(loop, args, words):
    code, out, err = run(loop, *args, input=GOOD)
    error_line(code, err, *words)
    assert out == ""


def test_input_directory_and_tick_count(loop, tmp_path):
    code, _, err = run(loop, "-i", tmp_path)
    error_line(code, err, "read", "Is a directory")
    code, out, err = run(loop, "-n", "2", input=GOOD * 5)
    assert code == 0 and len(out.splitlines()) == 2
    code, out, err = run(loop, "-n", "0", input=GOOD)
    assert code == 0 and out == ""
    (tmp_path / "in.txt").write_text(GOOD * 4)
    code, out, err = run(loop, "-i", tmp_path / "in.txt", "-o", tmp_path / "out.txt")
    assert code == 0 and out == "" and len((tmp_path / "out.txt").read_text().splitlines()) == 4


def test_fault_is_exit_1(loop):
    code, out, err = run(loop, input=GOOD + "nan -1.0 -0.6 0 0 0 10\n" + GOOD)
    assert code == 1 and "fault -3" in err
    last = out.splitlines()[-1].split()
    assert len(out.splitlines()) == 2 and last[-1] == "-3" and all(float(x) == 0 for x in last[:-1])


def test_closed_output_is_an_error_not_sigpipe(loop):
    p = subprocess.Popen([loop], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    p.stdout.close()                        # nobody reads the torques
    _, err = p.communicate(GOOD.encode() * 10, timeout=60)
    error_line(p.returncode, err.decode(), "write stdout", "Broken pipe")


def test_stalled_input_with_deadline(loop):
    """-r: a sample that does not come within its tick is an error (it blocked forever)."""
    p = subprocess.Popen([loop, "-r"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)
    p.stdin.write(GOOD.encode() * 2)
    p.stdin.flush()                         # and then nothing, with the pipe kept open
    try:
        code = p.wait(timeout=60)
    finally:
        p.kill() if p.poll() is None else None
        p.stdin.close()
    err = p.stderr.read().decode()
    error_line(code, err, "line 3", "no sample within its tick")
    assert len(p.stdout.read().decode().splitlines()) == 2
