"""The wheel (`pip install .`) carries everything a user runs: built, installed into a fresh venv, used there.

The fresh venv has no pip and no packages of its own: a .pth file lends it this environment's
site-packages for the dependencies (nothing is downloaded), but not the editable install, whose
finder is set up by a .pth file that a .pth-listed folder does not run. Every command runs outside the
checkout, so only the installed copy can be imported. numba compiles a new install's kernels afresh
(minutes on 2 cores): the installed copy's cache is seeded from the checkout's, which holds the very
same source bytes (same machine, the same file stamps), so the run loads them instead.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import time
import zipfile
from pathlib import Path

import httpx
import pytest

from bench.viewcost import free_port
from conftest import PATTERNS_DIR, ROOT

SOURCES = ["pyproject.toml", "README.md", "LICENSE", "engine", "server", "seamsim", "patterns", "static"]
NOT_SOURCE = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc", "*.egg-info", "build")


def _run(cmd: list, cwd: Path, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["NUMBA_NUM_THREADS"] = "1"
    return subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout, **kw)


def _seed_numba_cache(site: Path) -> None:
    """Copy the checkout's compiled kernels beside the installed engine, with the checkout's file stamps."""
    from engine.simulate import warm_up
    warm_up()  # the checkout's cache is current for these sources
    src, dst = ROOT / "engine", site / "engine"
    (dst / "__pycache__").mkdir(exist_ok=True)
    for f in (src / "__pycache__").iterdir():
        if f.suffix in (".nbi", ".nbc") or f.name == "seamsim-kernels.sha256":
            shutil.copy2(f, dst / "__pycache__" / f.name)
    for py in src.glob("*.py"):
        if (dst / py.name).read_bytes() == py.read_bytes():
            st = py.stat()
            os.utime(dst / py.name, ns=(st.st_atime_ns, st.st_mtime_ns))


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in SOURCES:
        p = ROOT / name
        (shutil.copytree(p, src / name, ignore=NOT_SOURCE) if p.is_dir() else shutil.copy2(p, src / name))
    r = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q",
              "-w", tmp / "dist", src], tmp)
    assert r.returncode == 0, r.stderr[-3000:]
    (wheel,) = (tmp / "dist").glob("seamsim-*.whl")
    venv = tmp / "venv"
    r = _run([sys.executable, "-m", "venv", "--without-pip", venv], tmp)
    assert r.returncode == 0, r.stderr
    py = venv / "bin" / "python"
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], tmp).stdout.strip())
    paths = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    (site / "seamsim-test-deps.pth").write_text("\n".join(paths) + "\n")
    r = _run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index", "-q", wheel], tmp)
    assert r.returncode == 0, r.stderr[-3000:]
    _seed_numba_cache(site)
    work = tmp / "work"
    work.mkdir()
    return {"wheel": wheel, "venv": venv, "py": py, "exe": venv / "bin" / "seamsim", "site": site, "work": work}


def test_the_wheel_carries_the_patterns_the_page_and_the_assets_not_the_bench(installed):
    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    for p in PATTERNS_DIR.iterdir():
        assert f"engine/patterns/{p.name}" in names
    for p in (ROOT / "static").iterdir():
        assert f"server/static/{p.name}" in names
    assert {"engine/assets/bodies/makehuman_hm08_body_cc0.obj", "engine/assets/fabrics/wang2011_summary.csv",
            "seamsim/cli.py", "engine/catalogue.py", "server/resources.py"} <= names
    assert any(n.endswith("licenses/LICENSE") for n in names)
    assert not [n for n in names if n.startswith(("bench/", "tests/")) or "/results/" in n]


def test_installed_engine_is_the_wheel_not_the_checkout(installed):
    r = _run([installed["py"], "-c", "import engine, server, seamsim; print(engine.__file__, server.__file__, "
              "seamsim.__file__)"], installed["work"])
    assert r.returncode == 0, r.stderr
    assert all(Path(f).is_relative_to(installed["site"]) for f in r.stdout.split())


def test_installed_patterns_lists_the_bundled_patterns(installed):
    r = _run([installed["exe"], "patterns"], installed["work"])
    assert r.returncode == 0, r.stderr
    rows = r.stdout.splitlines()
    assert sorted(row.split()[0] for row in rows) == sorted(p.stem for p in PATTERNS_DIR.glob("*.json"))
    assert all(str(installed["site"] / "engine" / "patterns") in row for row in rows)


def test_installed_assemble_of_a_bundled_pattern(installed):
    out, metrics = installed["work"] / "tube.glb", installed["work"] / "tube.json"
    r = _run([installed["exe"], "assemble", "tube", "--cell-cm", "3", "--quiet", "--out", out, "--metrics", metrics],
             installed["work"], timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert out.read_bytes()[:4] == b"glTF"
    m = json.loads(metrics.read_text())
    assert m["steps"] > 0 and m["particles"] > 0 and m["seam_gap_max_mm"] < 1.0


def test_installed_bench_says_where_the_benchmarks_are(installed):
    r = _run([installed["exe"], "bench", "--quick"], installed["work"])
    assert r.returncode == 2 and "source checkout" in r.stderr and "[bench]" in r.stderr


def test_installed_service_serves_the_page(installed):
    port = free_port()
    with (installed["work"] / "serve.log").open("w") as log:
        proc = subprocess.Popen([str(installed["exe"]), "serve", "--port", str(port), "--data-dir", "data"],
                                cwd=installed["work"], stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(600):
            assert proc.poll() is None, (installed["work"] / "serve.log").read_text()[-3000:]
            try:
                if httpx.get(base + "/healthz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        page = httpx.get(base + "/", timeout=10)
        assert page.status_code == 200 and "<html" in page.text.lower()
        for f in (ROOT / "static").iterdir():
            assert httpx.get(f"{base}/static/{f.name}", timeout=10).content == f.read_bytes()
        names = [p["name"] for p in httpx.get(base + "/api/patterns", timeout=10).json()]
        assert sorted(names) == sorted(p.stem for p in PATTERNS_DIR.glob("*.json"))
        options = {o["name"] for o in httpx.get(base + "/api/options", timeout=10).json()}  # the page's form
        assert {"sew_damping", "cell_cm", "wall_time_cap_s"} <= options
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
