"""The localizer node with `map_path` a site folder (the tests' three-room site, conftest
`tiny_site`): the real node process over DDS follows a walk from one room's cell into the next
and reports the active cell and the cell loads in /diagnostics; in this process, the published
pose becomes the site's prior and `~/relocalize` clears it, a pose received on `initialpose`
(read through the output pipeline backwards) becomes the prior too, the node's own
`initialpose` messages come back over DDS and are not taken, and another frame is refused."""
from __future__ import annotations

import contextlib
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from acesel_ros.core.alignment import Similarity
from acesel_ros.core.encoder import DEFAULT_WEIGHTS
from acesel_ros.core.geometry import make_pose, pose_error, quat_to_rotmat
from acesel_ros.data.ace_layout import read_ace_folder
from acesel_ros.io.camera_info import camera_model_from_msg
from acesel_ros.io.pose import pose_to_matrix
from acesel_ros.io.stamp import stamp_to_ns
from acesel_ros.ros.conversions import pose_with_covariance_stamped
from acesel_ros.ros.localizer_node import INITIALPOSE_QOS, LocalizerNode, _Job
from acesel_ros.site.localizer import SiteLocalizer

from ros_harness import (DOMAIN_ID, Client, NodeProcess, camera_info_msg, image_msg, node_env,
                         stamp, unique_namespace, wait_until)

pytestmark = pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason=(
    f"default encoder weights {DEFAULT_WEIGHTS.name} not built yet"))

PER_ROOM = 3  # query frames of each room the walk passes


@pytest.fixture(scope="module")
def walk(tiny_site):
    """Query frames of room 0, then of room 1."""
    frames = read_ace_folder(tiny_site.scene, "test")
    rooms = [[f for f in frames if tiny_site.room_of(f.name) == room] for room in (0, 1)]
    return rooms[0][:PER_ROOM] + rooms[1][:PER_ROOM]


def _msgs(f, t):
    img = f.load_image()
    h, w = img.shape[:2]
    return camera_info_msg(f.K, w, h, d=[0.0] * 5), image_msg(img, "mono8" if img.ndim == 2
                                                              else "rgb8", t)


def _diag(client) -> dict:
    with client.lock:
        st = client.diagnostics[-1] if client.diagnostics else None
    return {} if st is None else {kv.key: kv.value for kv in st.values}



def _drive(coroutine, poll_s: float = 0.01):
    """Run a coroutine callback (~/relocalize) to its end, as the executor would."""
    while True:
        try:
            coroutine.send(None)
        except StopIteration as done:
            return done.value
        time.sleep(poll_s)

def test_the_node_follows_a_walk_from_one_cell_into_the_next(tiny_site, walk, tmp_path):
    ns = unique_namespace()
    cmd = [sys.executable, "-m", "acesel_ros.ros.localizer_node", "--ros-args", "-r",
           f"__ns:={ns}", "-p", f"map_path:={tiny_site.site}", "-p", "device:=cpu",
           "-p", "max_rate_hz:=0.0", "-p", "map_frame:=site"]
    proc = NodeProcess(cmd, node_env(tmp_path / "ros_log"))
    client = None
    try:
        assert proc.wait_log("ready:", 90), proc.log
        client = Client(ns)
        assert client.wait_subscribers(15), proc.log
        seen = {}
        for i, f in enumerate(walk):
            t = stamp(100 + i)
            info, img = _msgs(f, t)
            assert client.publish_until([(client.info_pub, info), (client.image_pub, img)],
                                        lambda: stamp_to_ns(t) in client.stamps_ns(), 20.0,
                                        period=1.0), f"{f.name}: no pose\n{proc.log}"
            with client.lock:
                m = next(p for p in client.poses if stamp_to_ns(p.header.stamp) == stamp_to_ns(t))
            assert m.header.frame_id == "site"
            seen[f.name] = pose_error(pose_to_matrix(m.pose), f.pose)[1]
            room = tiny_site.room_of(f.name)
            want = tiny_site.cells[room]
            assert wait_until(lambda: _diag(client).get("active_cell") == want, 5.0), \
                (f.name, _diag(client))
            if i == PER_ROOM - 1:  # the room's later frames went to the prior's cell
                assert wait_until(lambda: int(_diag(client).get("queries_by_prior", 0))
                                  >= PER_ROOM - 1, 5.0), _diag(client)
        assert np.median(list(seen.values())) < 0.1, seen
        assert wait_until(lambda: int(_diag(client).get("poses_published", 0)) >= len(walk), 5.0)
        values = _diag(client)
        assert int(values["cell_loads"]) >= 2 and values["cell_evictions"] == "0"
        assert values["site_cells"] == "3" and values["cells_broken"] == "0"
        # the first image of room 1 found its cell by retrieval after the prior's cell failed
        assert int(values["queries_by_retrieval"]) >= 2, values
        with client.lock:
            hw = client.diagnostics[-1].hardware_id
        assert hw == tiny_site.site.name
        rc, seconds = proc.interrupt(timeout=5.0)
        assert rc == 0, proc.log
    finally:
        if client is not None:
            client.close()
        proc.stop()


@contextlib.contextmanager
def _active_node(tiny_site, *extra: Parameter):
    """A LocalizerNode in this process (own Context, not spun) configured and activated on the
    site, with base_frame set so that ~/relocalize is served, and `extra` parameters."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_ID)
    node = LocalizerNode(context=ctx, namespace=unique_namespace(), parameter_overrides=[
        Parameter("map_path", value=str(tiny_site.site)), Parameter("device", value="cpu"),
        Parameter("max_rate_hz", value=0.0), Parameter("base_frame", value="base_link"),
        Parameter("relocalize_timeout_s", value=0.1), *extra])
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS, node.last_failure
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        _loads_done(node.localizer)  # the warm start's cells (a camera's first image comes later)
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def site_node(tiny_site):
    with _active_node(tiny_site) as node:
        yield node


def test_the_site_parameters_set_the_cell_cache_and_cells_per_query(tiny_site, walk):
    with _active_node(tiny_site, Parameter("site_max_loaded_cells", value=1),
                      Parameter("site_cells_per_query", value=1),
                      Parameter("site_prior_margin_m", value=0.25),
                      Parameter("site_stop_inliers", value=150)) as node:
        loc = node.localizer
        assert (loc.max_loaded_cells, loc.cells_per_query, loc.margin) == (1, 1, 0.25)
        assert loc.stop_inliers == 150
        for i, f in enumerate(walk):  # room 0's queries, then room 1's
            _process(node, f, 30 + i)
            _loads_done(loc)  # a camera's next frame comes later: the loader has had the time
        c = loc.counters()
        # one cell a frame (site_cells_per_frame 1): the first query of room 1 ran the prior's
        # cell (room 0's) and found nothing; room 1's cell loaded meanwhile, for the next
        # frame's retrieval
        assert node.stats.totals["published"] >= len(walk) - 1
        assert c.by_retrieval >= 2 and c.answered_while_loading == 0
        assert c.loaded == ("c001",) and c.active_cell == "c001"
        # one cell at a time: every load after the first freed the one before
        assert c.loads >= 2 and c.evictions == c.loads - 1


def _loads_done(loc, timeout=30.0):
    deadline = time.monotonic() + timeout
    while loc.counters().loads_pending:
        assert time.monotonic() < deadline, loc.counters()
        time.sleep(0.02)


def _process(node, f, sec):
    info, img = _msgs(f, stamp(sec))
    node._process(_Job(img, False, camera_model_from_msg(info), time.monotonic(),
                       node._generation))


def test_the_published_pose_is_the_prior_and_relocalize_clears_it(site_node, walk):
    from std_srvs.srv import Trigger

    node = site_node
    loc = node.localizer
    assert isinstance(loc, SiteLocalizer) and loc.prior is None
    _process(node, walk[0], 10)
    assert node.stats.totals["published"] == 1
    np.testing.assert_allclose(loc.prior, walk[0].pose[:3, 3], atol=0.1)
    _process(node, walk[1], 11)
    assert loc.counters().by_prior == 1
    values = {kv.key: kv.value for kv in node.diagnostics().status[0].values}
    # the first query's pose from retrieval's first cell was strong enough (site_stop_inliers)
    # for its second cell not to run; the second query ran the prior's cell
    assert values["active_cell"] == "c000" and int(values["cell_loads"]) >= 1
    assert "c000" in values["cells_loaded"].split(",")
    assert values["queries_by_prior"] == "1" and values["queries_by_retrieval"] == "1"
    # ~/relocalize: no prior, so the next query searches the whole site
    response = _drive(node._on_relocalize(Trigger.Request(), Trigger.Response()))
    assert response.success is False and "no pose passed the gate" in response.message
    assert loc.prior is None
    _process(node, walk[2], 12)
    assert loc.counters().by_retrieval == 2 and loc.counters().by_prior == 1
    # a pose the gate does not pass is no prior
    node.localizer.clear_prior()
    node._gate.config = replace(node._gate.config, min_inliers=10**6)
    _process(node, walk[-1], 13)
    assert loc.prior is None and loc.active_cell == "c001"
    # activation clears it too
    loc.set_prior(walk[0].pose)
    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert loc.prior is None


def _initialpose(T, frame="map", sec=50):
    return pose_with_covariance_stamped(T, None, stamp(sec), frame)


def _values(node) -> dict:
    return {kv.key: kv.value for kv in node.diagnostics().status[0].values}


def test_an_initialpose_becomes_the_prior_and_the_next_query_goes_to_its_cell(site_node, walk):
    node, loc = site_node, site_node.localizer
    f = walk[PER_ROOM]  # room 1's first query frame
    assert _values(node)["prior_source"] == "none"
    # an output pipeline that moves everything: alignment (a similarity) and a base frame
    T_base_cam = make_pose(quat_to_rotmat([0.5, -0.5, 0.5, -0.5]), [0.2, 0.0, 1.0])
    alignment = Similarity(quat_to_rotmat([0.9239, 0.0, 0.0, 0.3827]), np.array([5.0, -3.0, 0.5]),
                           2.0)
    node._output = replace(node._output, alignment=alignment, T_base_cam=T_base_cam)
    T_map_base, _ = node._output.apply(f.pose, None)  # what RViz / Nav2 would send
    assert np.linalg.norm(T_map_base[:3, 3] - f.pose[:3, 3]) > 10.0
    node._on_initialpose(_initialpose(T_map_base))
    np.testing.assert_allclose(loc.prior, f.pose[:3, 3], atol=1e-9)  # the camera, site frame
    values = _values(node)
    assert values["prior_source"] == "initialpose" and values["initialposes_taken"] == "1"
    # configure loaded the first cells (up to site_max_loaded_cells, 4: all three) unasked
    assert loc.counters().loads == 3 and loc.counters().by_prior == 0
    _process(node, f, 20)
    c = loc.counters()
    assert node.stats.totals["published"] == 1
    # only the prior's cell ran: no retrieval, no load
    assert (c.by_prior, c.by_retrieval, c.active_cell, c.loaded[-1]) == (1, 0, "c001", "c001")
    assert c.loads == 3 and c.evictions == 0
    assert _values(node)["prior_source"] == "published"


def test_the_nodes_own_initialpose_is_not_taken_back(site_node, walk):
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.executors import SingleThreadedExecutor

    node, loc = site_node, site_node.localizer
    counts = node._initialpose_counts
    user = rclpy.create_node("rviz_like", context=node.context, namespace=node.get_namespace())
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    executor.add_node(user)

    def spin_until(pred, timeout=10.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not pred():
            executor.spin_once(timeout_sec=0.02)
        return pred()

    try:
        pub = user.create_publisher(PoseWithCovarianceStamped, "initialpose", INITIALPOSE_QOS)
        # the node's initialpose subscription matches its own publisher and the user's
        assert spin_until(lambda: node._initialpose_pub.get_subscription_count() >= 1
                          and pub.get_subscription_count() >= 1)
        node.set_parameters([Parameter("publish_initialpose", value=True)])
        _process(node, walk[0], 30)  # published on pose and initialpose
        assert node._initialpose_sent and loc.prior is not None
        node._clear_prior()  # as ~/relocalize does: the echo must not bring that pose back
        assert spin_until(lambda: counts["own_ignored"] >= 1), counts
        assert loc.prior is None and counts["taken"] == 0
        assert _values(node)["prior_source"] == "none"
        # a pose from anyone else on the topic is taken (base_link = camera here)
        T = walk[PER_ROOM].pose
        pub.publish(_initialpose(T, sec=31))
        assert spin_until(lambda: counts["taken"] == 1), counts
        np.testing.assert_allclose(loc.prior, T[:3, 3], atol=1e-9)
        assert counts["own_ignored"] == 1 and _values(node)["initialposes_own_ignored"] == "1"
    finally:
        executor.shutdown(timeout_sec=1.0)
        user.destroy_node()


class _Log:
    def __init__(self):
        self.warnings = []

    def warning(self, text):
        self.warnings.append(text)

    def info(self, text):
        pass


def test_an_initialpose_in_another_frame_is_refused_with_one_warning(site_node, walk,
                                                                     monkeypatch):
    node, loc = site_node, site_node.localizer
    log = _Log()
    monkeypatch.setattr(node, "get_logger", lambda: log)
    for sec in (40, 41, 42):
        node._on_initialpose(_initialpose(walk[0].pose, "odom", sec))
    assert loc.prior is None and node._initialpose_counts["refused"] == 3
    assert len(log.warnings) == 1, log.warnings  # throttled
    assert node._initialpose_topic in log.warnings[0] and "'odom'" in log.warnings[0]
    assert node._initialpose_topic.endswith("/initialpose")
    bad = _initialpose(walk[0].pose)
    bad.pose.pose.orientation.w = bad.pose.pose.orientation.x = 0.0
    bad.pose.pose.orientation.y = bad.pose.pose.orientation.z = 0.0
    node._on_initialpose(bad)
    assert loc.prior is None and "quaternion is zero" in log.warnings[-1]
    values = _values(node)
    assert values["prior_source"] == "none" and values["initialposes_refused"] == "4"
