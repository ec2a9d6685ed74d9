"""End to end: a synthetic scene recorded as a bag (mono8 images, camera info, /tf with a
body frame, /tf_static extrinsic, 32FC1 depth) -> read_bag_frames -> train_map -> Localizer on
the scene's test split, within a bound. The scene is the suite's shared one (conftest.py): every
frame read from the bag equals the folder's, a short map of the bag's frames equals a short map
of the folder's, so the shared map of the folder (the tests' tiny schedule) stands for the
bag's full map, and the bag path is held to test_end_to_end.py's standard without a second
full mapping run."""
import numpy as np
import pytest

from acesel_ros.core.geometry import invert, pose_error
from bag_fixtures import IMG, INFO, TFM, BagWriter, OPTICAL_IN_LINK, T0_NS, axis_angle

from acesel_ros.core import trainer
from acesel_ros.core.encoder import DEFAULT_WEIGHTS  # noqa: E402
from acesel_ros.core.localizer import Localizer  # noqa: E402
from acesel_ros.core.geometry import make_pose  # noqa: E402
from acesel_ros.data.ace_layout import read_ace_folder  # noqa: E402
from acesel_ros.data.bag.options import BagSource  # noqa: E402
from acesel_ros.data.bag.reader import read_bag_frames  # noqa: E402
from tiny_config import tiny_preset

pytestmark = [pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(),
                                 reason=f"default encoder weights {DEFAULT_WEIGHTS.name} not built yet"),
              pytest.mark.xdist_group("mapped_scene")]  # one worker runs the users of the shared map

EXTRINSIC = make_pose(axis_angle([0, 1, 0], 5.0) @ OPTICAL_IN_LINK, [0.15, -0.02, 0.3])


def write_bag(path, frames, kind="mcap"):
    """Record ACE frames as a bag; TF carries map -> base_link, the camera hangs off it."""
    with BagWriter(path, kind) as bw:
        m = bw.m
        bw.write("/tf_static", TFM, T0_NS, m.tf([m.transform(T0_NS, EXTRINSIC, "base_link",
                                                            "camera_optical")]))
        for i, fr in enumerate(frames):
            t = T0_NS + i * 100_000_000
            img = fr.load_image()
            assert img.ndim == 2  # the synthetic renderer is grey
            h, w = img.shape
            body = fr.pose @ invert(EXTRINSIC)
            bw.write("/tf", TFM, t, m.tf([m.transform(t, body, "map", "base_link")]))
            bw.write("/cam/camera_info", INFO, t, m.camera_info(t, fr.K, h, w))
            bw.write("/cam/image", IMG, t, m.image(t, img, "mono8"))
            bw.write("/cam/depth", IMG, t, m.image(t, fr.load_depth().astype(np.float32), "32FC1"))
    return path


SHORT = 30  # head iterations of the two short maps compared


def test_map_from_bag_equals_the_folder_map_and_localizes(mapped_scene, tmp_path):
    truth = read_ace_folder(mapped_scene.scene, split="train")
    bag = write_bag(tmp_path / "rec", truth)

    frames, summary = read_bag_frames(BagSource(bag, "/cam/image", tf_parent="map",
                                                tf_child="camera_optical",
                                                depth_topic="/cam/depth"), progress=False)
    assert summary["used"] == len(truth) and summary["with_depth"] == len(truth)
    for a, b in zip(frames, truth):  # the bag path adds no error, on every frame
        assert np.abs(a.pose - b.pose).max() < 1e-6 and np.allclose(a.K, b.K)
        assert np.array_equal(a.load_image(), b.load_image())
        assert np.array_equal(a.load_depth(), b.load_depth().astype(np.float32))

    # The trainer gives the bag's frames what it gives the folder's: two short maps fill the
    # same buffer and end on the same loss, within 1 % (they differ by rounding: the poses agree
    # to 1e-6). A depth that the bag path scaled 5 % off moves that loss by 3.7 %.
    # (Random sampling: the attention's top share is a threshold that such rounding may tip
    # for a cell, and the buffers would then differ.)
    # a scene memory (rows labelled from the bag's depth) lets the short map localize
    short = tiny_preset(max_iterations=SHORT, sampling={"strategy": "random"},
                        memory_rows=20_000, memory_dims=32)
    runs = {name: trainer.train_map(source, tmp_path / f"{name}.acesel", short, progress=False)
            for name, source in (("bag", frames), ("folder", truth))}
    bag_s, dir_s = runs["bag"], runs["folder"]
    assert bag_s["buffer"] == dir_s["buffer"] and bag_s["with_depth"] and bag_s["frames"] == 60
    bag_h, dir_h = bag_s["heads"][0], dir_s["heads"][0]
    assert bag_h["iterations"] == dir_h["iterations"] == SHORT
    assert bag_h["final_loss"] == pytest.approx(dir_h["final_loss"], rel=1e-2)
    assert bag_h["final_inlier10"] == pytest.approx(dir_h["final_inlier10"], abs=0.02)

    # The bag's own map localizes the test split within the bound that test_end_to_end.py
    # holds the shared map to.
    loc = Localizer(tmp_path / "bag.acesel", device="cpu")
    errs = []
    for fr in read_ace_folder(mapped_scene.scene, split="test"):
        res = loc.localize(fr.load_image(), fr.K)
        errs.append(pose_error(res.pose, fr.pose) if res.ok else (180.0, 10.0))
    rot = np.median([e[0] for e in errs])
    trans = np.median([e[1] for e in errs])
    assert rot < 5.0 and trans < 0.25, f"median error {rot:.2f} deg, {trans:.3f} m ({errs})"
