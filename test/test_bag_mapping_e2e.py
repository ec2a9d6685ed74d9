"""End to end: a synthetic scene recorded as a bag (mono8 images, camera info, /tf with a
body frame, /tf_static extrinsic, 32FC1 depth) -> read_bag_frames -> train_map (the tests'
tiny schedule, `tiny_preset`) -> Localizer on the scene's test split, within a bound. Slow: one
mapping run (the scene and bound match test_end_to_end.py, so the bag path is held to the same
standard)."""
import numpy as np
import pytest

from acesel_ros.core.geometry import invert, pose_error
from bag_fixtures import IMG, INFO, TFM, BagWriter, OPTICAL_IN_LINK, T0_NS, axis_angle

from acesel_ros.core import trainer
from acesel_ros.core.config import preset  # noqa: E402
from acesel_ros.core.encoder import DEFAULT_WEIGHTS  # noqa: E402
from acesel_ros.core.localizer import Localizer  # noqa: E402
from acesel_ros.core.geometry import make_pose  # noqa: E402
from acesel_ros.data.ace_layout import read_ace_folder  # noqa: E402
from acesel_ros.data.bag.options import BagSource  # noqa: E402
from acesel_ros.data.bag.reader import read_bag_frames  # noqa: E402
from acesel_lab.scenes.synthetic import generate_scene  # noqa: E402
from tiny_config import tiny_preset

pytestmark = pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(),
                                reason=f"default encoder weights {DEFAULT_WEIGHTS.name} not built yet")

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


def test_map_from_bag_and_localize(tmp_path):
    scene = generate_scene(tmp_path / "scene", seed=11, n_train=60, n_test=12, height=240)
    truth = read_ace_folder(scene, split="train")
    bag = write_bag(tmp_path / "rec", truth)

    frames, summary = read_bag_frames(BagSource(bag, "/cam/image", tf_parent="map",
                                                tf_child="camera_optical",
                                                depth_topic="/cam/depth"), progress=False)
    assert summary["used"] == len(truth) and summary["with_depth"] == len(truth)
    for a, b in zip(frames, truth):  # the bag path adds no error
        assert np.abs(a.pose - b.pose).max() < 1e-6 and np.allclose(a.K, b.K)
    assert np.array_equal(frames[5].load_image(), truth[5].load_image())
    assert np.array_equal(frames[5].load_depth(), truth[5].load_depth().astype(np.float32))

    out = tmp_path / "bag.acesel"
    trainer.train_map(frames, out, tiny_preset(), progress=False)
    loc = Localizer(out, device="cpu")
    errs = []
    for fr in read_ace_folder(scene, split="test"):
        res = loc.localize(fr.load_image(), fr.K)
        errs.append(pose_error(res.pose, fr.pose) if res.ok else (180.0, 10.0))
    rot = np.median([e[0] for e in errs])
    trans = np.median([e[1] for e in errs])
    assert rot < 5.0 and trans < 0.25, f"median error {rot:.2f} deg, {trans:.3f} m ({errs})"
