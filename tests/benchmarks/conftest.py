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


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A tiny dataset, one per test module (tests that damage it damage only their module's)."""
    from simdata.config import DATA_PRESETS
    from simdata.generate import generate_dataset

    root = tmp_path_factory.mktemp("bench") / "ds"
    generate_dataset(DATA_PRESETS["tiny"], root, workers=1, progress=False, preset="tiny")
    return root
