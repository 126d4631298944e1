"""core.native_stderr: Blender's known EGL start-up lines go to the debug log, every other line
printed to file descriptor 2 reaches the terminal."""

import os

from turntable_scanner.core.native_stderr import Window, is_known_noise

EGL = b"EGL Error (0x3009): EGL_BAD_MATCH: Arguments are inconsistent (for example, a valid context requires " \
      b"buffers not supplied by a valid surface).\n"


def test_window_keeps_the_known_egl_lines_in_the_log_and_passes_the_rest_through(tmp_path, capfd):
    log = tmp_path / "native.log"
    with Window("test", log) as w:
        assert w.is_open
        os.write(2, EGL * 3 + b"Error: a real problem in native code\n")
        os.write(2, b"a last line without its newline")
    err = capfd.readouterr().err
    assert "EGL" not in err
    assert "Error: a real problem in native code\n" in err and "a last line without its newline" in err
    text = log.read_text()
    assert text.count("EGL Error (0x3009)") == 3 and "a real problem" in text and "pid" in text
    assert not list(tmp_path.glob("*.tmp"))  # the window's own file is gone once appended to the log
    os.write(2, b"after the window\n")  # fd 2 is the terminal again
    assert capfd.readouterr().err == "after the window\n"
    assert w.close() == [] and not w.is_open  # closing twice does nothing


def test_only_the_known_lines_count_as_noise():
    assert is_known_noise(EGL) and is_known_noise(EGL.rstrip())
    assert not is_known_noise(b"EGL Error (0x3003): EGL_BAD_ALLOC\n")  # another EGL error is real
    assert not is_known_noise(b"Error: EGL_BAD_MATCH somewhere else\n")
    assert not is_known_noise(b"Segmentation fault\n")


def test_processes_at_once_each_get_their_own_lines_back(tmp_path):
    import subprocess
    import sys
    code = ("import os, sys, time; from turntable_scanner.core.native_stderr import Window\n"
            "w = Window('t', sys.argv[1]); w.open(); os.write(2, ('line of ' + sys.argv[2] + '\\n').encode())\n"
            "time.sleep(0.5); w.close()\n")
    log = tmp_path / "shared.log"
    procs = [subprocess.Popen([sys.executable, "-c", code, str(log), name], stderr=subprocess.PIPE, text=True)
             for name in ("a", "b")]
    errs = [p.communicate(timeout=60)[1] for p in procs]
    assert errs == ["line of a\n", "line of b\n"]
    assert log.read_text().count("line of") == 2
