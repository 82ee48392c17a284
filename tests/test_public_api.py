"""The names the README and docs/ use exist, and the packages' small public API imports without pulling torch
into processes that need none (generation workers)."""

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def documented_names() -> list[str]:
    found = set()
    for doc in DOCS:
        found |= set(re.findall(r"\b(?:simdata|fiptr|benchmarks)(?:\.[A-Za-z_]\w*)+", doc.read_text()))
    return sorted(n for n in found if not n.endswith(".py"))  # `model/fiptr.py` is a file, not a name


def resolve(name: str) -> object:
    """The object a dotted name means: its longest importable module prefix, then attributes."""
    parts = name.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj: object = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for attr in parts[cut:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(name)


def test_the_docs_name_things():
    names = documented_names()
    assert {"simdata.SimBEVDataset", "fiptr.metrics.InstanceMetrics", "benchmarks.curves"} <= set(names)
    missing = []
    for name in names:
        try:
            resolve(name)
        except (ImportError, AttributeError) as e:
            missing.append(f"{name}: {e}")
    assert missing == []


@pytest.mark.parametrize(
    ("package", "names"),
    [
        ("simdata", ["SimBEVDataset", "collate", "BEVGrid", "DatasetConfig", "DATA_PRESETS", "generate_dataset"]),
        (
            "fiptr",
            [
                "RunConfig",
                "RUN_PRESETS",
                "build_model",
                "build_criterion",
                "InstanceMetrics",
                "load_checkpoint",
            ],
        ),  # fmt: skip
    ],
)
def test_the_public_api_imports_and_is_what_it_names(package, names):
    module = importlib.import_module(package)
    assert sorted(module.__all__) == sorted(names) == sorted(module._HOME)
    for name in names:  # the thing itself, from the module it is said to live in, not a wrapper, copy or alias
        obj = getattr(module, name)
        assert obj is getattr(importlib.import_module(module._HOME[name]), name), name
        assert name.isupper() or obj.__name__ == name, name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        module.nope  # noqa: B018


def test_importing_the_packages_does_not_import_torch():
    code = "import sys, simdata, fiptr; from simdata import DATA_PRESETS; assert 'torch' not in sys.modules"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
