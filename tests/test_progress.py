import io

from sim_tasks.app.progress import Progress


def test_no_bar_when_not_a_terminal():
    out = io.StringIO()
    p = Progress(10, stream=out, delay_s=0)
    for i in range(10):
        p.update(i + 1)
    p.close()
    assert out.getvalue() == ""


def test_bar_draws_after_the_delay_when_enabled():
    out = io.StringIO()
    p = Progress(4, label="x", stream=out, delay_s=0, rate_hz=1e9, enabled=True)
    for i in range(4):
        p.update(i + 1)
    p.close()
    assert "4/4 steps" in out.getvalue() and out.getvalue().endswith("\n")
