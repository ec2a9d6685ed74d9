"""acesel-evaluate's scores: thresholds and the translation error relative to the camera spread."""
import numpy as np

from acesel_ros.cli.evaluate import score, spread, table


def poses_on_a_line(xs):
    out = []
    for x in xs:
        T = np.eye(4)
        T[0, 3] = x
        out.append(T)
    return out


def test_spread_is_the_largest_distance_from_the_mean_camera():
    assert spread(poses_on_a_line([0.0, 2.0, 4.0])) == 2.0
    assert spread(poses_on_a_line([1.0, 1.0])) > 0  # never zero: it divides


def test_translation_error_relative_to_the_spread_is_unit_free():
    gts = poses_on_a_line([0.0, 2.0, 4.0])
    rows = [{"ok": True, "pose": T.copy()} for T in gts]
    for r, dx in zip(rows, (0.03, 0.2, 0.4)):
        r["pose"][0, 3] += dx
    _, s = score(rows, gts)
    assert np.isclose(s["median_trans_cm"], 20.0) and np.isclose(s["median_trans_pct_spread"], 10.0)
    assert np.isclose(s["within_5cm_5deg_pct"], 100.0 / 3)
    # the same scene in other units (x 10): the share of the spread does not change, centimetres do
    scaled = [T.copy() for T in gts]
    rows10 = [{"ok": True, "pose": r["pose"].copy()} for r in rows]
    for T in scaled + [r["pose"] for r in rows10]:
        T[:3, 3] *= 10.0
    _, s10 = score(rows10, scaled)
    assert np.isclose(s10["median_trans_pct_spread"], 10.0) and np.isclose(s10["median_trans_cm"], 200.0)
    rows[1]["ok"] = False
    _, s = score(rows, gts)
    assert np.isclose(s["median_trans_pct_spread"], 20.0)  # 0.03, 0.4, inf -> median 0.4 of 2.0
    assert "camera spread | 20.00 %" in table(s)
