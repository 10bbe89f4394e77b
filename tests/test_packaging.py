"""The wheel: what `pip install .` installs carries the data, the teaching notebooks, the licence and the metadata.

`.ci/run` installs that wheel into a fresh virtual environment and runs `gpnoise demo --quick` and
`gpnoise notebooks` there (.ci/installed), outside the clone.
"""

from __future__ import annotations

import email
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SKIP = shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info", "__pycache__", "_build", "generated",
                              ".pytest_cache", ".ruff_cache")  # fmt: skip


def test_the_wheel_carries_the_data_the_notebooks_and_the_licence(tmp_path):
    source = tmp_path / "src"
    shutil.copytree(ROOT, source, symlinks=True, ignore=SKIP)
    built = subprocess.run([sys.executable, "-c", "import sys; from setuptools import build_meta; "
                            "print(build_meta.build_wheel(sys.argv[1]))", str(tmp_path / "dist")],
                           cwd=source, capture_output=True, text=True)  # fmt: skip
    assert built.returncode == 0, built.stderr[-2000:]
    wheel = tmp_path / "dist" / built.stdout.strip().splitlines()[-1]
    with zipfile.ZipFile(wheel) as archive:
        names = set(archive.namelist())
        metadata = email.message_from_bytes(archive.read(next(n for n in names if n.endswith(".dist-info/METADATA"))))
        entry_points = archive.read(next(n for n in names if n.endswith(".dist-info/entry_points.txt"))).decode()
    notebooks = sorted(path.name for path in (ROOT / "notebooks").glob("*.ipynb"))
    assert len(notebooks) == 4
    assert {f"gpnoise/apps/teaching/{name}" for name in notebooks} <= names
    data = ("groundtruth.txt", "rgbdslam.txt", "PROVENANCE.md")
    assert {f"gpnoise/data/tum_fr1_xyz/{name}" for name in data} <= names
    assert any(name.endswith(".dist-info/licenses/LICENSE") for name in names)
    assert not any(name.startswith(("tests/", "docs/", "benchmarks/")) for name in names)
    assert metadata["License-Expression"] == "MIT" and metadata["Requires-Python"] == ">=3.12"
    assert "Intended Audience :: Science/Research" in metadata.get_all("Classifier")
    assert "gpnoise = gpnoise.apps.cli:main" in entry_points
