import pytest


@pytest.fixture(params=[True, False], ids=["matplotlib", "opencv"])
def matplotlib(request, monkeypatch):
    """Each chart test twice: drawn with matplotlib (skipped where it is absent) and with the OpenCV fallback;
    the value says which."""
    from benchmarks import figures

    if request.param:
        pytest.importorskip("matplotlib")
    else:
        monkeypatch.setattr(figures, "have_matplotlib", lambda: False)
    return request.param
