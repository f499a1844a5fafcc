"""A real browser against the real service: Debian chromium driven by playwright, `seamsim serve`
on a loopback port. Loads the page, shows validation errors next to their fields, uploads a pattern
file, submits, watches the live view render the garment (pixels, not the DOM), pauses and toggles
the colours in the view, waits for done, downloads the GLB and loads it with trimesh.

Artefacts (screenshots) go to test-artifacts/. Needs /usr/bin/chromium (`apt-get install -y
chromium`; .ci/run installs it); without it the test is skipped with a loud warning.
"""

from __future__ import annotations

import json
import signal
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import PATTERNS_DIR
from server_util import final, running, wait_job

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]

# Justified skip: the test needs a real browser; .ci/run installs Debian's chromium, so this only
# fires on a machine without it, and says so loudly.
if not CHROMIUM.exists():
    msg = ("\n" + "!" * 78 + "\n!! BROWSER TEST SKIPPED: /usr/bin/chromium is missing (apt-get install -y chromium)"
           "\n" + "!" * 78)
    warnings.warn(msg)
    print(msg)
    pytest.skip("/usr/bin/chromium is missing: install it with `apt-get install -y chromium` "
                "(.ci/run does) to run the real-browser test", allow_module_level=True)

playwright = pytest.importorskip("playwright.sync_api", reason="playwright is in the test extra")
import httpx  # noqa: E402
import trimesh  # noqa: E402
from PIL import Image  # noqa: E402

from bench.viewcost import free_port, start_service  # noqa: E402


def saturated_pixels(png: Path) -> tuple[int, int]:
    """(strongly coloured pixels, non-background pixels) in the scene area of a live-view screenshot
    (left 65 %, below the WebGL notice, clear of the axes gizmo)."""
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    h, w, _ = img.shape
    region = img[int(0.25 * h):int(0.88 * h), int(0.10 * w):int(0.65 * w)]
    sat = region.max(axis=2) - region.min(axis=2)
    return int((sat > 90).sum()), int((region.min(axis=2) < 200).sum())


@pytest.fixture
def service(tmp_path):
    port = free_port()
    proc = start_service(tmp_path / "data", port, log=tmp_path / "service.log")
    yield f"http://127.0.0.1:{port}"
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(20)
    except Exception:
        proc.kill()


def test_browser_upload_watch_download(service, tmp_path):
    base = service
    ARTIFACTS.mkdir(exist_ok=True)
    good = json.loads((PATTERNS_DIR / "tube.json").read_text())
    good.update(name="browser-tube", cell_size=2.0)
    good_file = tmp_path / "browser-tube.json"
    good_file.write_text(json.dumps(good))
    bad = dict(good, pieces=[dict(good["pieces"][0], outline=[[0, 0], [10, 10], [10, 0], [0, 10]]),
                             good["pieces"][1]])
    bad_file = tmp_path / "broken.json"
    bad_file.write_text(json.dumps(bad))
    api = lambda url: httpx.get(base + url, timeout=30).json()  # noqa: E731

    from playwright.sync_api import expect, sync_playwright
    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(str(tmp_path / "profile"), executable_path=str(CHROMIUM),
                                                    headless=True, args=ARGS, accept_downloads=True,
                                                    viewport={"width": 1100, "height": 850})
        try:
            page = ctx.new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(base + "/")
            page.wait_for_selector("#pattern-name option[value=tube]", state="attached")
            page.wait_for_selector("#fabric option[value=royal-target]", state="attached")

            # validation errors appear next to the field at fault
            page.set_input_files("#pattern-file", str(bad_file))
            expect(page.locator("#err-pattern li").first).to_contain_text("self-intersecting", timeout=15_000)
            assert page.locator("[data-field=pattern].has-error").count() == 1
            page.set_input_files("#pattern-file", str(good_file))
            # "More options" is built from GET /api/options: one field per job option, by group
            page.wait_for_selector("#more-options details[data-group=staging] #sew-damping", state="attached")
            page.click("details summary")  # "More options": its job and assembly groups are open
            page.fill("#cell-cm", "0.01")
            page.click("#validate")
            expect(page.locator("#err-cell_cm li").first).to_contain_text("greater than or equal to 0.1")
            expect(page.locator("#err-cell_cm li").first).to_contain_text("[0.1, 20] cm")  # bounds and unit
            assert page.locator("#err-pattern li").count() == 0
            page.fill("#cell-cm", "")

            # a valid upload: pick body and fabric, submit
            page.select_option("#body", "none")
            page.select_option("#fabric", "royal-target")
            page.click("details[data-group=staging] > summary")
            page.fill("#sew-time-max", "1.5")
            page.fill("#drape-time-max", "1")
            page.click("details[data-group=contact] > summary")
            page.select_option("#self-collision", "false")  # a boolean option: default / on / off
            page.click("#submit")
            expect(page.locator("#form-message")).to_contain_text("queued", timeout=15_000)
            row = page.locator("#job-rows tr[data-job]").first
            job_id = row.get_attribute("data-job")
            opts = api(f"/api/jobs/{job_id}")["options"]
            assert opts["fabric"] == "royal-target" and opts["self_collision"] is False and opts["sew_time_max"] == 1.5
            # hold the simulation while the software renderer draws (it is slow on 2 shared cores); the view's button resumes it
            wait_job(api, job_id, running, 60, "running")
            assert httpx.post(f"{base}/api/jobs/{job_id}/pause").json()["paused"]
            expect(row.locator(".state")).to_have_text("paused", timeout=10_000)
            progress = float(row.locator("[role=progressbar]").get_attribute("aria-valuenow"))

            # the live view in the page: wait for the garment's pixels
            row.locator("[data-view]").click()
            frame_el = page.locator("#viewer-frame")
            view = page.frame_locator("#viewer-frame")
            expect(view.get_by_text("Tension colours")).to_be_visible(timeout=30_000)
            shot = ARTIFACTS / "browser-live-view.png"
            coloured = 0
            for _ in range(60):
                page.wait_for_timeout(500)
                frame_el.screenshot(path=str(shot))
                coloured, drawn = saturated_pixels(shot)
                if coloured > 400:
                    break
            assert coloured > 400, f"no garment in the live view ({coloured} coloured pixels); see {shot}"
            page.screenshot(path=str(ARTIFACTS / "browser-page.png"), full_page=True)
            expect(view.get_by_text("paused")).to_be_visible()
            expect(view.get_by_text("-5.0")).to_be_visible()  # the colour scale with its unit line
            expect(view.get_by_text("largest principal strain, in %", exact=False)).to_be_visible()
            assert view.locator("text=Share").count() == 0

            # plain fabric: the tension colours go away, the garment stays
            view.get_by_text("Tension colours").click()
            plain = ARTIFACTS / "browser-live-view-plain.png"
            for _ in range(40):
                page.wait_for_timeout(500)
                frame_el.screenshot(path=str(plain))
                c2, d2 = saturated_pixels(plain)
                if c2 < coloured * 0.2:
                    break
            assert c2 < coloured * 0.2 and d2 > 0.5 * drawn, (coloured, drawn, c2, d2)
            view.get_by_text("Tension colours").click()

            # play from the view; the job list's progress moves on to done
            view.get_by_role("button", name="Play").click()
            job = wait_job(api, job_id, final, 120, "finished")
            assert job["state"] == "done", job
            expect(row.locator(".state")).to_have_text("done", timeout=15_000)
            assert float(row.locator("[role=progressbar]").get_attribute("aria-valuenow")) == 100 > progress
            expect(view.get_by_text("done")).to_be_visible(timeout=15_000)
            frame_el.screenshot(path=str(ARTIFACTS / "browser-final-view.png"))

            # download the GLB from the job list and load it
            with page.expect_download() as dl:
                row.get_by_role("link", name="GLB").click()
            path = tmp_path / dl.value.suggested_filename
            dl.value.save_as(str(path))
            assert path.suffix == ".glb"
            mesh = trimesh.load(str(path), force="mesh")
            assert len(mesh.faces) > 100 and np.isfinite(mesh.vertices).all()
            assert not errors, errors

            # the API docs render offline (local Swagger UI assets)
            docs = ctx.new_page()
            docs.goto(base + "/docs")
            expect(docs.locator(".opblock").first).to_be_visible(timeout=20_000)
            assert docs.locator(".opblock").count() >= 15
        finally:
            ctx.close()
