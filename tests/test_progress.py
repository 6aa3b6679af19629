"""Progress bars: drawn on a terminal, silent otherwise or when quiet."""
import io

from flexjax._util.progress import bars_enabled, progress


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_silent_off_a_terminal_and_when_quiet(monkeypatch):
    monkeypatch.delenv("FLEXJAX_PROGRESS", raising=False)
    stream = io.StringIO()
    assert not bars_enabled(stream=stream)
    assert list(progress(range(3), stream=stream)) == [0, 1, 2]
    with progress(total=5, stream=stream) as bar:
        bar.update(2)
        bar.set_postfix_str("loss 1.0")
    assert bar.n == 2 and stream.getvalue() == ""
    assert not bars_enabled(quiet=True, stream=_Tty())


def test_drawn_on_a_terminal_and_forced_by_env(monkeypatch):
    monkeypatch.delenv("FLEXJAX_PROGRESS", raising=False)
    tty = _Tty()
    assert list(progress(range(4), desc="steps", stream=tty)) == [0, 1, 2, 3]
    assert "steps" in tty.getvalue()
    monkeypatch.setenv("FLEXJAX_PROGRESS", "0")
    assert not bars_enabled(stream=_Tty())
    monkeypatch.setenv("FLEXJAX_PROGRESS", "1")
    assert bars_enabled(stream=io.StringIO())
