"""anerf view as a browser sees it: the page over HTTP, the scene over viser's websocket (frustums of a
dataset, rendered frames of a fitted scene and a generator, the code buttons), the command line, and a
real headless Chromium where one is installed."""

from __future__ import annotations

import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.request

import numpy as np
import pytest

pytest.importorskip("viser", reason="anerf view needs viser (pip install 'anerf[viewer]')")

from PIL import Image  # noqa: E402

from anerf.viewer.app import Viewer, ViewerSettings  # noqa: E402
from anerf.viewer.client import BrowserLikeClient  # noqa: E402
from anerf.viewer.sources import ViewCamera, open_source  # noqa: E402


def _jpeg(data: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def _frames(client: BrowserLikeClient) -> list[np.ndarray]:
    return [_jpeg(m["rgb_data"]) for m in client.received if m["type"] == "BackgroundImageMessage" and m["rgb_data"]]


def _start_c2w(source) -> np.ndarray:
    from anerf.geometry import look_at
    import torch

    s = source.setup
    return look_at(torch.tensor(s.position), torch.tensor(s.look_at), up=torch.tensor(s.up)).numpy()


@pytest.fixture
def serve():
    viewers = []

    def start(source, **settings):
        v = Viewer(source, port=0, settings=ViewerSettings(**settings))
        viewers.append(v)
        return v

    yield start
    for v in viewers:
        v.stop()


def test_the_page_is_served_over_http(tiny_scene, serve):
    import viser

    viewer = serve(open_source(tiny_scene))
    with urllib.request.urlopen(viewer.url, timeout=10) as r:
        assert r.status == 200 and "text/html" in r.headers["Content-Type"]
        page = r.read().decode()
    assert page.lstrip().lower().startswith("<!doctype html") and "<script" in page
    # the page is viser's client of the installed version (the server refuses any other)
    shipped = (os.path.dirname(viser.__file__) + "/client/build/index.html")
    assert page == open(shipped, encoding="utf-8").read()


def test_a_dataset_arrives_as_frustums_with_images_coloured_by_split(tiny_scene, serve):
    from anerf.viewer.sources import SPLIT_COLORS

    source = open_source(tiny_scene)
    viewer = serve(source)
    with BrowserLikeClient(viewer.port) as client:
        client.wait_for(lambda m: m["type"] == "ReplayDoneMessage")
        frustums = [m for m in client.received if m["type"] == "CameraFrustumMessage"]
        positions = {m["name"]: m["position"] for m in client.received if m["type"] == "SetPositionMessage"}
        orientations = {m["name"]: m["wxyz"] for m in client.received if m["type"] == "SetOrientationMessage"}
    assert len(frustums) == len(source.views) == sum(source.splits.values())
    by_split = {}
    for i, (m, view) in enumerate(zip(sorted(frustums, key=lambda m: int(m["name"].rsplit("/", 1)[1])),
                                      source.views)):
        assert m["name"].startswith(f"/cameras/{view.split}/")
        by_split.setdefault(view.split, set()).add(tuple(m["props"]["color"]))
        assert np.isclose(m["props"]["fov"], view.fov_y) and np.isclose(m["props"]["aspect"], 1.0)
        assert np.allclose(positions[m["name"]], view.c2w[:3, 3], atol=1e-6)
        from anerf.viewer.sources import wxyz_to_matrix

        assert np.allclose(wxyz_to_matrix(orientations[m["name"]]), view.c2w[:3, :3], atol=1e-6)
        thumb = _jpeg(m["props"]["_image_data"])  # the view's own image on its frustum
        assert thumb.shape == (10, 10, 3)
        assert np.abs(thumb.astype(float) - source.thumbnail(i)).mean() < 12
    assert by_split == {s: {SPLIT_COLORS[s]} for s in source.splits}


def test_clicking_a_frustum_moves_the_camera_into_it(tiny_scene, serve):
    source = open_source(tiny_scene)
    viewer = serve(source)
    view = source.views[3]
    name = f"/cameras/{view.split}/00003"
    with BrowserLikeClient(viewer.port) as client:
        client.wait_for(lambda m: m["type"] == "ReplayDoneMessage")
        setup = source.setup
        client.send_camera(_start_c2w(source), setup.fov_y, look_at=setup.look_at, up=setup.up)
        client.collect(0.3)
        sent_at = len(client.received)
        client.send("SceneNodeClickMessage", name=name, instance_index=None, ray_origin=[0.0, 0.0, 0.0],
                    ray_direction=[0.0, 0.0, 1.0], screen_pos=[0.5, 0.5], modifier=None, owner="")
        client.wait_for(lambda m: m["type"] == "SetCameraPositionMessage"
                        and np.allclose(m["position"], view.c2w[:3, 3], atol=1e-5))
        client.collect(0.5)
    after = client.received[sent_at:]
    look = next(m for m in after if m["type"] == "SetCameraLookAtMessage")
    fov = next(m for m in after if m["type"] == "SetCameraFovMessage")
    assert np.isclose(fov["fov"], view.fov_y)
    direction = np.asarray(look["look_at"]) - view.c2w[:3, 3]
    assert np.allclose(direction / np.linalg.norm(direction), view.c2w[:3, 2], atol=1e-5)  # along its optical axis


def test_a_fitted_scene_renders_the_browser_camera_preview_first_then_still(tiny_fit_run, serve):
    source = open_source(tiny_fit_run)
    assert serve(source).still_height == 10  # by default the fitted images' height
    viewer = serve(source, frame_time=1e-6, min_height=4, settle=0.2, height=40)
    cams = source.data.train
    with BrowserLikeClient(viewer.port) as client:
        client.wait_for(lambda m: m["type"] == "ReplayDoneMessage")
        client.send_camera(cams.c2w[1].double().numpy(), source.setup.fov_y, width=400, height=200)
        client.wait_for(lambda m: m["type"] == "BackgroundImageMessage" and m["rgb_data"]
                        and _jpeg(m["rgb_data"]).shape[0] == 40)
    frames = _frames(client)
    deadline = time.monotonic() + 5  # the server records a frame just after sending it
    while len(viewer.frames) < 4 and time.monotonic() < deadline:
        time.sleep(0.01)
    # the server renders the preview at the smallest size (no time to spare), then twice the rows each,
    # then the still frame
    assert [(f.kind, f.height) for f in viewer.frames] == [("preview", 4), ("refine", 8), ("refine", 16),
                                                           ("still", 40)]
    # viser's send buffer replaces a background image still queued by the next one, so a loaded machine's
    # browser may skip a refinement: it sees those frames in order, ending with the still frame
    heights = [f.shape[0] for f in frames]
    assert heights[-1] == 40 and heights == sorted(set(heights)) and set(heights) <= {4, 8, 16, 40}
    assert all(f.shape[1] == 2 * f.shape[0] for f in frames)  # the canvas' aspect
    expected = source.render(ViewCamera(cams.c2w[1].double().numpy(), source.setup.fov_y, 2.0), 40)
    assert np.abs(frames[-1].astype(float) - expected).mean() < 8  # JPEG


def test_a_moving_camera_gets_previews_sized_by_the_frame_time(tiny_fit_run, serve):
    source = open_source(tiny_fit_run)
    viewer = serve(source, frame_time=10.0, height=64, settle=5.0)  # a slow budget: preview = still size
    rows = viewer.preview_height(1.0)
    assert rows == 64
    viewer.settings.frame_time = 1e-9
    assert viewer.preview_height(1.0) == viewer.settings.min_height
    viewer.settings.frame_time = 0.05
    spp = viewer._seconds_per_pixel
    expected = int(np.sqrt(0.05 / spp))
    assert viewer.preview_height(1.0) == min(64, max(16, expected))


def _button(client, label):
    return next(m["uuid"] for m in client.received if m["type"] == "GuiButtonMessage" and m["props"]["label"] == label)


def test_a_generator_renders_and_its_buttons_change_shape_or_appearance(tiny_gan_run, serve):
    source = open_source(tiny_gan_run)
    viewer = serve(source, height=16, settle=0.1, frame_time=10.0, seed=0)
    with BrowserLikeClient(viewer.port) as client:
        client.wait_for(lambda m: m["type"] == "ReplayDoneMessage")
        client.send_camera(_start_c2w(source), source.setup.fov_y, width=320, height=320)
        client.wait_for(lambda m: m["type"] == "BackgroundImageMessage" and m["rgb_data"])
        first = _frames(client)[-1]
        assert first.shape == (16, 16, 3)
        shape_seed, app_seed = source.shape_seed, source.appearance_seed
        client.send("GuiUpdateMessage", uuid=_button(client, "new appearance"), updates={"value": True})
        n = len(_frames(client))
        client.wait_for(lambda m: m["type"] == "BackgroundImageMessage" and m["rgb_data"]
                        and len(_frames(client)) > n)
        assert source.shape_seed == shape_seed and source.appearance_seed != app_seed
        second = _frames(client)[-1]
        assert np.abs(second.astype(float) - first).mean() > 0.5  # another appearance, another picture
        # the seed boxes show the new seed
        client.wait_for(lambda m: m["type"] == "GuiUpdateMessage" and m["updates"].get("value") == source.appearance_seed)
        client.send("GuiUpdateMessage", uuid=_button(client, "new shape"), updates={"value": True})
        n = len(_frames(client))
        client.wait_for(lambda m: m["type"] == "BackgroundImageMessage" and m["rgb_data"]
                        and len(_frames(client)) > n)
        assert source.shape_seed != shape_seed
    expected = source.render(ViewCamera(_start_c2w(source), source.setup.fov_y, 1.0), 16)
    assert np.abs(_frames(client)[-1].astype(float) - expected).mean() < 8


def _wait_line(proc, seconds=60.0) -> str:
    start = time.monotonic()
    line = proc.stdout.readline()
    assert line, f"anerf view printed nothing in {time.monotonic() - start:.0f} s: {proc.stderr.read()}"
    return line


def test_the_command_serves_a_dataset_until_sigterm(tiny_scene):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "anerf.cli", "view", str(tiny_scene), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        first = json.loads(_wait_line(proc))
        assert first["kind"] == "dataset" and first["serving"].startswith("http://127.0.0.1:")
        port = int(first["serving"].rsplit(":", 1)[1])
        with urllib.request.urlopen(first["serving"], timeout=10) as r:
            assert r.status == 200
        with BrowserLikeClient(port) as client:
            client.wait_for(lambda m: m["type"] == "CameraFrustumMessage")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1]) == {"frames": 0}
    assert "open http://127.0.0.1:" in err


def test_the_command_refuses_what_it_cannot_show(tmp_path, capsys):
    from anerf.cli import main

    (tmp_path / "x").mkdir()
    assert main(["view", str(tmp_path / "x"), "--port", "0"]) == 2
    assert f"error: {tmp_path / 'x'}: nothing to view here" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["view", str(tmp_path), "--port", "70000"])
    assert exc.value.code == 2
    assert "argument --port: must be a port number in 0..65535" in capsys.readouterr().err


def test_other_commands_start_without_viser(tmp_path):
    code = ("import sys\n"
            "class Block:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name == 'viser' or name.startswith('viser.'):\n"
            "            raise ImportError('viser blocked')\n"
            "sys.meta_path.insert(0, Block())\n"
            "from anerf.cli import main, COMMANDS\n"
            "import anerf.viewer.sources\n"
            "for c in COMMANDS:\n"
            "    try:\n"
            "        main([c, '--help'])\n"
            "    except SystemExit as e:\n"
            "        assert e.code == 0, c\n"
            "assert 'viser' not in sys.modules\n"
            "print('ok')\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="no headless browser: Debian's chromium is not installed "
                                             "(apt-get install chromium)")
def test_a_real_headless_browser_shows_the_fitted_scene(tiny_fit_run, serve, tmp_path):
    source = open_source(tiny_fit_run)
    viewer = serve(source, settle=0.1)
    shot = tmp_path / "page.png"
    # the page's scripts get a virtual-time budget; on a loaded machine 6 s may pass before the websocket
    # opens, so a page that sent nothing is loaded once more with a longer budget
    for budget in (6000, 30000):
        run = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-dev-shm-usage",
                              "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--window-size=800,600",
                              f"--virtual-time-budget={budget}", f"--screenshot={shot}", viewer.url],
                             capture_output=True, text=True, timeout=180)
        assert run.returncode == 0, run.stderr[-2000:]
        if viewer.frames:
            break
    # the page ran viser's client: it connected, sent its camera and received rendered frames
    assert viewer.frames, "the browser never sent a camera (no frame rendered)"
    frame = viewer.frames[-1]
    assert frame.height == viewer.still_height and frame.width > 0
    picture = np.asarray(Image.open(shot).convert("RGB"))
    assert picture.shape == (600, 800, 3) and picture.std() > 5  # not a blank page
