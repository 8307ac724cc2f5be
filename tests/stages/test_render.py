"""The render stage: images bag, frames table, PNGs, streaming."""

import tracemalloc

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from capturekit.core.camera.noise import counter_noise
from capturekit.core.mission.vision_frames import scene_at
from capturekit.errors import ArtifactError
from capturekit.io.images import read_png
from capturekit.io.parquet import read_table
from capturekit.io.ros_messages import TYPESTORE, image_message
from capturekit.io.rosbag import (
    add_stereo_topics,
    open_bag,
    read_stereo_frames,
    storage_file,
)
from capturekit.stages.render import (
    FRAMES_SCHEMA,
    RenderImagesConfig,
    render_images,
)
from capturekit.stages.simulate import SimulateConfig, simulate
from tests.conftest import short

pytest.importorskip("moderngl")
pytest.importorskip("dartpy")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    sc = short(1.0)
    run = tmp_path_factory.mktemp("render") / "run"
    sim = simulate(SimulateConfig(sc, run, quiet=True))
    res = render_images(RenderImagesConfig(sc, run, quiet=True, png_frames=(0, 2), workers=1))
    return sc, run, sim.truth, res


def test_vision_rate_stamps_and_frames_table(rendered):
    _, run, truth, res = rendered
    assert res.frames == 5  # t = 0, 0.25, …, 1.0
    cols, meta = read_table(run / "frames.parquet", FRAMES_SCHEMA)
    np.testing.assert_array_equal(cols["frame"], np.arange(5))
    np.testing.assert_array_equal(cols["stamp_ns"], np.arange(5) * 250_000_000)
    row = 100  # t = 0.5 s at 200 Hz
    np.testing.assert_array_equal(cols["r1_r2_position_x"][2], truth.r1_r2_position_xyz[row, 0])
    assert meta["vision_rate_hz"] == 4.0


def test_any_reader_decodes_the_rendered_pixels(rendered):
    sc, run, truth, _ = rendered
    from capturekit.render.renderer import Renderer

    renderer = Renderer(sc)
    state = scene_at(sc, truth, 200)  # frame 4, t = 1.0 s
    # The counter generator's noise, from its numpy twin (the shader draws it in the stage).
    expected_left = counter_noise(
        renderer.render_state(state, "base_left"), sc.noise, sc.seed, 4, 0
    )
    renderer.release()
    with AnyReader([storage_file(run / "images")]) as reader:
        conns = [c for c in reader.connections if c.topic == "/camera/left/image_raw"]
        msgs = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]
        infos = [c for c in reader.connections if c.topic == "/camera/right/camera_info"]
        info = next(reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(infos))
    assert len(msgs) == 5 and msgs[4].encoding == "mono8"
    got = np.asarray(msgs[4].data).reshape(msgs[4].height, msgs[4].width)
    np.testing.assert_array_equal(got, expected_left)
    assert info.p[3] == pytest.approx(-info.k[0] * 0.36)
    frames = list(read_stereo_frames(run / "images"))
    assert [f.index for f in frames] == list(range(5))
    np.testing.assert_array_equal(frames[4].left, expected_left)
    assert frames[4].time_s == pytest.approx(1.0)


def test_png_export(rendered):
    _, run, _, _ = rendered
    clean = read_png(run / "png" / "frame00000_left_clean.png")
    noisy = read_png(run / "png" / "frame00000_left_noisy.png")
    assert clean.shape == noisy.shape == (512, 512)
    # Noise: black space becomes a ~20 grey-level background.
    assert clean[:50, :50].mean() < 2 and 15 < noisy[:50, :50].mean() < 25
    frames = list(read_stereo_frames(run / "images"))
    np.testing.assert_array_equal(frames[0].left, noisy)


def test_two_workers_give_the_same_images(rendered, tmp_path):
    sc, run, _, _ = rendered
    import shutil

    other = tmp_path / "run"
    shutil.copytree(run, other)
    render_images(RenderImagesConfig(sc, other, quiet=True, workers=2))
    for a, b in zip(
        read_stereo_frames(run / "images"),
        read_stereo_frames(other / "images"),
        strict=True,
    ):
        np.testing.assert_array_equal(a.left, b.left)
        np.testing.assert_array_equal(a.right, b.right)


def test_memory_stays_flat_with_frames(tmp_path):
    peaks = []
    for duration in (0.5, 4.0):
        sc = short(duration)
        run = tmp_path / f"run{duration}"
        simulate(SimulateConfig(sc, run, quiet=True))
        tracemalloc.start()
        render_images(RenderImagesConfig(sc, run, quiet=True, workers=1))
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    # 3 vs 17 frames (0.5 MB of pixels each): the peak does not grow with the count.
    assert peaks[1] < peaks[0] + 3_000_000, peaks


def test_corrupt_image_names_the_frame(tmp_path):
    bag_path = tmp_path / "images"
    good = np.zeros((4, 4), np.uint8)
    with open_bag(bag_path) as bag:
        add_stereo_topics(bag)
        for k in range(3):
            left = image_message(k, "l", good)
            if k == 2:
                left.data = left.data[:-3]
            bag.write("/camera/left/image_raw", k, left)
            bag.write("/camera/right/image_raw", k, image_message(k, "r", good))
    with pytest.raises(ArtifactError, match=r"frame 2 on /camera/left/image_raw: corrupt image"):
        list(read_stereo_frames(bag_path))
    assert TYPESTORE  # the typestore the bag was written with
