"""Stream benchmark of the `localizer` node (not a test): a camera stream from another process
(diagnostics/stream_publisher.py) into the real node over real DDS, for every combination of
format, size, rate, publisher QoS, background load and Fast DDS setting asked for.

For each combination it reports images sent, received by the node, localized and published,
the images the node counts as lost in transport, the median and p95 latency from image stamp
to pose received here, and the publisher's achieved rate and publish-call time. One node runs
per image transport and DDS setting (image_qos auto follows each publisher); each row appends
one JSON line to OUT/stream.jsonl, so a stopped run resumes where it stopped. Ends with a
markdown table (OUT/stream.md) and a plot (OUT/stream.png).

    python -m acesel_lab.diagnostics.bench_stream --map MAP --scene SCENE --out runs/stream \
        --formats rgb8,bgr8,mono8,jpeg --sizes 640x480,1280x720 --rates 15,30 \
        --qos best_effort,reliable --loads none,two_threads --duration 60
    # transport remedies: the Fast DDS settings, raw and compressed
    python -m acesel_lab.diagnostics.bench_stream ... --dds default,shm,large_data

--loads two_threads runs two busy processes (one per core of this machine) beside the node and
the publisher. --dds: default (Fast DDS as installed), shm (config/fastdds_shm.xml on both
sides), shm_driver / shm_node (on one side only), large_data (FASTDDS_BUILTIN_TRANSPORTS=
LARGE_DATA on both sides). --no-node publishes with nothing subscribed (the driver's own rate).
"""
from __future__ import annotations

import argparse
import itertools
import json
import multiprocessing
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

import acesel_ros
from acesel_ros.cli.common import run_main

PRODUCT_PATH = str(Path(acesel_ros.__file__).resolve().parents[1])
SHM_PROFILE = str(Path(PRODUCT_PATH) / "config" / "fastdds_shm.xml")
DDS = {  # name -> (node's extra env, driver's extra env)
    "default": ({}, {}),
    "shm": ({"FASTRTPS_DEFAULT_PROFILES_FILE": SHM_PROFILE},
            {"FASTRTPS_DEFAULT_PROFILES_FILE": SHM_PROFILE}),
    "shm_driver": ({}, {"FASTRTPS_DEFAULT_PROFILES_FILE": SHM_PROFILE}),
    "shm_node": ({"FASTRTPS_DEFAULT_PROFILES_FILE": SHM_PROFILE}, {}),
    "large_data": ({"FASTDDS_BUILTIN_TRANSPORTS": "LARGE_DATA"},
                   {"FASTDDS_BUILTIN_TRANSPORTS": "LARGE_DATA"}),
}
LOADS = ("none", "two_threads")
KEYS = ("dds", "format", "size", "rate", "qos", "load", "node")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--map", required=True, help="map file (.acesel) or site folder")
    p.add_argument("--scene", required=True, help="ACE-layout folder: its test images are sent")
    p.add_argument("--out", required=True, help="output folder (stream.jsonl is resumed)")
    p.add_argument("--formats", default="rgb8,bgr8,mono8,jpeg")
    p.add_argument("--sizes", default="640x480,1280x720")
    p.add_argument("--rates", default="15,30")
    p.add_argument("--qos", default="best_effort,reliable")
    p.add_argument("--loads", default="none,two_threads")
    p.add_argument("--dds", default="default")
    p.add_argument("--duration", type=float, default=60.0, help="seconds per row (default 60)")
    p.add_argument("--max-rate-hz", type=float, default=5.0, help="node max_rate_hz (default 5)")
    p.add_argument("--image-qos", default="auto", help="node image_qos (default auto)")
    p.add_argument("--no-node", action="store_true",
                   help="no node: the publisher alone (its rate and publish calls unloaded)")
    p.add_argument("--startup-timeout", type=float, default=180.0)
    a = p.parse_args(argv)
    a.formats, a.sizes = a.formats.split(","), a.sizes.split(",")
    a.rates = [float(r) for r in a.rates.split(",")]
    a.qos, a.loads, a.dds = a.qos.split(","), a.loads.split(","), a.dds.split(",")
    for name, values, allowed in (("--loads", a.loads, LOADS), ("--dds", a.dds, DDS)):
        bad = [v for v in values if v not in allowed]
        if bad:
            p.error(f"{name}: unknown {', '.join(bad)} (choose from {', '.join(allowed)})")
    return a


def _spin_forever(parent: int) -> None:
    """A busy core for the loaded rows, until its parent goes (killed or not)."""
    x, n = 0, 0
    while True:
        x = (x * 1103515245 + 12345) & 0x7FFFFFFF
        n += 1
        if n % 2_000_000 == 0 and os.getppid() != parent:
            return


class BackgroundLoad:
    """Two busy processes (one per core here) while the context is open."""

    def __init__(self, kind: str):
        self.kind, self.procs = kind, []

    def __enter__(self):
        if self.kind == "two_threads":
            ctx = multiprocessing.get_context("spawn")
            self.procs = [ctx.Process(target=_spin_forever, args=(os.getpid(),), daemon=True)
                          for _ in range(2)]
            for pr in self.procs:
                pr.start()
        return self

    def __exit__(self, *exc):
        for pr in self.procs:
            pr.terminate()
            pr.join(5)


class Receiver:
    """This process's ROS side: the node's poses (latency from the image stamp) and its
    /diagnostics values."""

    def __init__(self, domain: int, ns: str):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy, self.ns = rclpy, ns
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("acesel_bench_stream", context=self.ctx)
        self.lock = threading.Lock()
        self.poses: list[tuple[float, float]] = []  # (stamp, received), wall clock
        self.diag: dict = {}
        self.history: list[tuple[float, dict]] = []  # (wall time, the node's values)
        self.node.create_subscription(PoseStamped, f"{ns}/pose", self._on_pose, 100)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        threading.Thread(target=self._spin, daemon=True).start()

    def _spin(self):
        while self.ctx.ok():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                return

    def _on_pose(self, msg):
        now = time.time()
        with self.lock:
            self.poses.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, now))

    def _on_diag(self, msg):
        for st in msg.status:
            if st.name.startswith(self.ns.strip("/") + "/"):
                values = {kv.key: kv.value for kv in st.values}
                with self.lock:
                    self.diag = dict(values, _at=time.monotonic())
                    self.history.append((time.time(), values))

    def totals(self, wait_fresh: float = 2.5) -> dict:
        """The node's diagnostics, waiting for one newer than now."""
        t = time.monotonic()
        deadline = t + wait_fresh
        while time.monotonic() < deadline:
            with self.lock:
                if self.diag.get("_at", 0) > t:
                    return dict(self.diag)
            time.sleep(0.05)
        with self.lock:
            return dict(self.diag)

    def count_at(self, key: str, t: float):
        """The node's counter `key` at wall time t, interpolated between the diagnostics
        (1 Hz) around it; None without one before and one after."""
        with self.lock:
            hist = [(at, int(v[key])) for at, v in self.history if key in v]
        before = [h for h in hist if h[0] <= t]
        after = [h for h in hist if h[0] > t]
        if not before or not after:
            return None
        (t0, c0), (t1, c1) = before[-1], after[0]
        return c0 + (c1 - c0) * (t - t0) / (t1 - t0)

    def close(self):
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.ctx)


def start_node(a, domain: int, ns: str, transport: str, env_extra: dict, log_dir: Path,
               log_file: Path):
    """The node in its own process; its output goes to `log_file` (appended) as well."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=str(log_dir),
               PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([PRODUCT_PATH, os.environ.get("PYTHONPATH", "")]),
               **env_extra)
    cmd = [sys.executable, "-m", "acesel_ros.ros.localizer_node", "--ros-args",
           "-r", f"__ns:={ns}", "-p", f"map_path:={a.map}",
           "-p", f"max_rate_hz:={float(a.max_rate_hz)}", "-p", f"image_transport:={transport}",
           "-p", f"image_qos:={a.image_qos}"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    log: list[str] = []

    def read():
        with log_file.open("a") as f:
            for ln in proc.stdout:
                log.append(ln.rstrip())
                f.write(ln)
                f.flush()
    threading.Thread(target=read, daemon=True).start()
    t0 = time.monotonic()
    while not any("ready:" in ln for ln in log):
        if proc.poll() is not None or time.monotonic() - t0 > a.startup_timeout:
            raise SystemExit("bench_stream: the node did not start:\n" + "\n".join(log[-30:]))
        time.sleep(0.1)
    return proc, log


def stop_node(proc) -> None:
    """SIGINT, as a user stops the node; killed after 10 s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def publish(a, row: dict, domain: int, ns: str, env_extra: dict, out: Path) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain),
               PYTHONPATH=os.pathsep.join([PRODUCT_PATH, os.environ.get("PYTHONPATH", "")]),
               **env_extra)
    cmd = [sys.executable, "-m", "acesel_lab.diagnostics.stream_publisher", "--scene", a.scene,
           "--namespace", ns, "--format", row["format"], "--size", row["size"],
           "--rate", str(row["rate"]), "--qos", row["qos"], "--duration", str(a.duration),
           "--out", str(out), "--wait-subscriber", "0" if a.no_node else "20"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True,
                       timeout=a.duration + 120)
    if r.returncode != 0:
        raise SystemExit(f"bench_stream: the publisher failed:\n{r.stderr[-3000:]}")
    return json.loads(out.read_text())


def pct(xs, q):
    return round(float(np.percentile(xs, q)), 1) if len(xs) else None


def measure(a, row, domain, ns, rx: Receiver | None, pub_env, tmp: Path) -> dict:
    started = time.time()
    with BackgroundLoad(row["load"]):
        pub = publish(a, row, domain, ns, pub_env, tmp / "pub.json")
    time.sleep(1.5)  # the last frames' poses
    after = rx.totals() if rx else {}
    # the node's counters when the counted frames began (the publisher's warm-up frames,
    # while image_qos auto follows the new publisher, are not counted)
    t_first = (pub["first_stamp"] or 0.0) - 0.5 / row["rate"]

    def delta(key):
        try:
            at_start = rx.count_at(key, t_first)
            return None if at_start is None else int(round(int(after[key]) - at_start))
        except (KeyError, ValueError):
            return None

    result = dict(row, started=round(started, 1), ended=round(time.time(), 1), **{k: pub[k] for k in ("sent", "achieved_hz", "publish_ms_p50",
                                              "publish_ms_p95", "publish_ms_max", "bytes",
                                              "seconds")})
    if rx is not None:
        lo, hi = pub["first_stamp"] or 0.0, (pub["last_stamp"] or 0.0) + 1e-6
        with rx.lock:
            lat = [1e3 * (got - st) for st, got in rx.poses if lo <= st <= hi]
        # the counters lag by up to a diagnostics period: received etc. from the deltas
        result.update(received=delta("images_received"), localized=delta("images_localized"),
                      published_counter=delta("poses_published"), poses=len(lat),
                      lost_in_transport=delta("images_lost_in_transport"),
                      dropped_stale=delta("dropped_stale"),
                      latency_ms_p50=pct(lat, 50), latency_ms_p95=pct(lat, 95),
                      image_qos=after.get("image_qos", ""))
        result["received_pct"] = (round(100.0 * result["received"] / pub["sent"], 1)
                                  if pub["sent"] and result["received"] is not None else None)
        result["pose_rate_hz"] = round(len(lat) / pub["seconds"], 2) if pub["seconds"] else None
    return result


def rows_of(a):
    for dds, fmt, size, rate, qos, load in itertools.product(
            a.dds, a.formats, a.sizes, a.rates, a.qos, a.loads):
        yield {"dds": dds, "format": fmt, "size": size, "rate": rate, "qos": qos,
               "load": load, "node": not a.no_node}


def key(row) -> tuple:
    return tuple(row[k] for k in KEYS)


def write_table(results: list[dict], path: Path) -> None:
    head = ("| DDS | format | size | Hz | publisher | load | sent | received | localized | "
            "poses | lost (node's estimate) | latency p50 / p95 ms | publisher Hz | "
            "publish call p95 ms |")
    lines = [head, "|" + " --- |" * (head.count("|") - 1)]
    for r in results:
        recv = (f"{r['received']} ({r['received_pct']} %)" if r.get("received") is not None
                else "–")
        lat = (f"{r['latency_ms_p50']} / {r['latency_ms_p95']}"
               if r.get("latency_ms_p50") is not None else "–")
        lines.append(
            f"| {r['dds']} | {r['format']} | {r['size']} | {r['rate']:g} | {r['qos']} | "
            f"{r['load']} | {r['sent']} | {recv} | {r.get('localized', '–')} | "
            f"{r.get('poses', '–')} | {r.get('lost_in_transport', '–')} | {lat} | "
            f"{r['achieved_hz']} | {r['publish_ms_p95']} |")
    path.write_text("\n".join(lines) + "\n")


def plot(results: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = [r for r in results if r.get("received_pct") is not None]
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(max(8, 0.35 * len(rows)), 5))
    x = np.arange(len(rows))
    ax.bar(x, [r["received_pct"] for r in rows],
           color=["tab:green" if r["qos"] == "reliable" else "tab:orange" for r in rows])
    ax.set_xticks(x, [f"{r['dds']} {r['format']} {r['size']} {r['rate']:g}Hz {r['load']}"
                      for r in rows], rotation=90, fontsize=7)
    ax.set_ylabel("images received by the node, % of sent")
    ax.set_title("camera stream into the localizer (green: reliable, orange: best effort)")
    ax.set_ylim(0, 105)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _main(argv) -> int:
    a = parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    jsonl = out / "stream.jsonl"
    done = {}
    if jsonl.is_file():
        for line in jsonl.read_text().splitlines():
            r = json.loads(line)
            done[key(r)] = r
    todo = [r for r in rows_of(a) if key(r) not in done]
    domain = random.SystemRandom().randint(1, 100)
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS="")
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    groups: dict[tuple, list] = {}
    for r in todo:
        groups.setdefault((r["dds"], "compressed" if r["format"] == "jpeg" else "raw"),
                          []).append(r)
    bar = tqdm(total=len(todo), desc="stream rows", unit="row")
    with tempfile.TemporaryDirectory(prefix="acesel_stream_") as tmpname:
        tmp = Path(tmpname)
        for (dds, transport), rows in groups.items():
            node_env, pub_env = DDS[dds]
            ns = f"/stream{os.getpid()}_{dds}_{transport}"
            proc = rx = None
            try:
                log_file = out / f"node_{dds}_{transport}.log"
                if not a.no_node:
                    proc, log = start_node(a, domain, ns, transport, node_env, tmp / "ros_log",
                                           log_file)
                    rx = Receiver(domain, ns)
                for row in rows:
                    if proc is not None and proc.poll() is not None:  # say so, start again
                        tqdm.write(f"the node exited with status {proc.returncode} (its output: "
                                   f"{log_file}); starting it again")
                        proc, log = start_node(a, domain, ns, transport, node_env,
                                               tmp / "ros_log", log_file)
                    r = measure(a, row, domain, ns, rx, pub_env, tmp)
                    if proc is not None and proc.poll() is not None:
                        tqdm.write(f"the node exited during {key(row)}: row not kept")
                        bar.update(1)
                        continue
                    with jsonl.open("a") as f:
                        f.write(json.dumps(r) + "\n")
                    done[key(r)] = r
                    bar.update(1)
                    bar.set_postfix_str(f"{row['format']} {row['size']} {row['qos']} "
                                        f"{row['load']}: {r.get('received_pct')} %")
            finally:
                if rx is not None:
                    rx.close()
                if proc is not None:
                    stop_node(proc)
    bar.close()
    return summarise([done[key(r)] for r in rows_of(a) if key(r) in done], out, jsonl)


def summarise(rows: list[dict], out: Path, jsonl: Path) -> int:
    """The table (printed and OUT/stream.md) and the plot of `rows`; 0 if any row was kept."""
    write_table(rows, out / "stream.md")
    plot(rows, out / "stream.png")
    print((out / "stream.md").read_text())
    print(f"rows: {len(rows)}; table {out / 'stream.md'}, plot {out / 'stream.png'}, "
          f"data {jsonl}")
    return 0 if rows else 1


def main(argv=None) -> int:
    return run_main("bench_stream", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
