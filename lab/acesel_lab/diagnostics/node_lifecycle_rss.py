"""Memory over repeated configure/cleanup cycles of the managed `localizer` node (not a test).

Starts the real node (`python -m acesel_ros.ros.localizer_node`, autostart false, CPU) in its
own process and ROS domain (loopback discovery only), then drives it from here over DDS with
lifecycle_msgs/srv/ChangeState: `configure` (loads map + encoder) and `cleanup` (frees them),
--cycles times (optionally with activate/deactivate in between), and prints the node's
resident memory (VmRSS from /proc) after each transition. Without --map it writes a map with
freshly initialised heads of the given layout (load/free cost is that of a trained map of the
same layout; it would not localize anything). Ends with one JSON line of the summary.

    python -m acesel_lab.diagnostics.node_lifecycle_rss  # 20 cycles, 1 head of width 512
    python -m acesel_lab.diagnostics.node_lifecycle_rss --map scene.acesel --cycles 50 --activate
"""
from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import acesel_ros
from acesel_ros.cli.common import run_main

# the node runs on the acesel_ros this process imports (a checkout or an install)
PRODUCT_PATH = str(Path(acesel_ros.__file__).resolve().parents[1])


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def write_fresh_map(path: Path, heads: int, width: int, blocks: int, height: int) -> None:
    """A map file with untrained modules, stored as the trainer stores them."""
    import torch

    from acesel_ros.core.attention import SpatialAttention
    from acesel_ros.core.config import MappingConfig
    from acesel_ros.core.encoder import load_encoder
    from acesel_ros.core.head import RegressionHead
    from acesel_ros.core.mapcheck import MAP_FORMAT
    from acesel_ros.core.mapfile import save_map
    from acesel_ros.core.maplayout import attention_tensors, head_tensors

    torch.manual_seed(0)
    encoder, sha = load_encoder(None, "cpu")
    centres = [[float(j), 0.0, 2.0] for j in range(heads)]
    tensors = {}
    for j, c in enumerate(centres):
        tensors.update(head_tensors(RegressionHead(width=width, blocks=blocks, centre=c), j))
    tensors.update(attention_tensors(SpatialAttention()))
    meta = {"format": MAP_FORMAT, "encoder_sha256": sha, "encoder_arch": encoder.arch,
            "image_height": height, "head_width": width, "head_blocks": blocks,
            "num_heads": heads, "cluster_centres": centres,
            "config": MappingConfig(image_height=height, head_width=width, head_blocks=blocks,
                                    heads=heads).to_dict(),
            "summary": {"frames": 0, "heads": [{"centre": c} for c in centres]}}
    save_map(path, tensors, meta)


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--map", default=None, help="map file (default: write an untrained one)")
    p.add_argument("--cycles", type=int, default=20)
    p.add_argument("--activate", action="store_true",
                   help="also activate + deactivate in each cycle")
    p.add_argument("--heads", type=int, default=1)
    p.add_argument("--head-width", type=int, default=512)
    p.add_argument("--head-blocks", type=int, default=1)
    p.add_argument("--image-height", type=int, default=480)
    args = p.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="acesel_rss_"))
    map_path = Path(args.map) if args.map else tmp / "fresh.acesel"
    if not args.map:
        write_fresh_map(map_path, args.heads, args.head_width, args.head_blocks,
                        args.image_height)
    domain = random.SystemRandom().randint(101, 200)
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                      ROS_STATIC_PEERS="", ROS_LOG_DIR=str(tmp / "ros_log"))
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    env = dict(os.environ, PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join([PRODUCT_PATH, os.environ.get("PYTHONPATH", "")]))
    ns = f"/rss{domain}"
    cmd = [sys.executable, "-m", "acesel_ros.ros.localizer_node", "--ros-args",
           "-r", f"__ns:={ns}", "-p", "autostart:=false", "-p", f"map_path:={map_path}",
           "-p", "device:=cpu"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    log: list[str] = []
    threading.Thread(target=lambda: log.extend(ln.rstrip() for ln in proc.stdout),
                     daemon=True).start()

    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    rclpy.init()
    node = rclpy.create_node("acesel_rss_client")
    client = node.create_client(ChangeState, f"{ns}/localizer/change_state")

    def change(label: str) -> tuple[bool, float]:
        t0 = time.monotonic()
        fut = client.call_async(ChangeState.Request(transition=Transition(label=label)))
        rclpy.spin_until_future_complete(node, fut, timeout_sec=120)
        if not fut.done() or not fut.result().success:
            raise SystemExit(f"{label} failed:\n" + "\n".join(log[-20:]))
        return True, time.monotonic() - t0

    rows = []
    try:
        if not client.wait_for_service(timeout_sec=60):
            raise SystemExit("node did not come up:\n" + "\n".join(log[-20:]))
        time.sleep(0.5)
        start = rss_mib(proc.pid)
        print(f"map {map_path} ({map_path.stat().st_size / 2**20:.1f} MiB); node pid "
              f"{proc.pid}; RSS before the first configure {start:.1f} MiB")
        print(f"{'cycle':>5} {'configure_s':>11} {'rss_configured_MiB':>18} "
              f"{'rss_cleaned_MiB':>15}")
        for i in range(1, args.cycles + 1):
            _, t_conf = change("configure")
            configured = rss_mib(proc.pid)
            if args.activate:
                change("activate")
                change("deactivate")
            change("cleanup")
            cleaned = rss_mib(proc.pid)
            rows.append({"cycle": i, "configure_s": round(t_conf, 3),
                         "rss_configured_mib": round(configured, 1),
                         "rss_cleaned_mib": round(cleaned, 1)})
            print(f"{i:>5} {t_conf:>11.2f} {configured:>18.1f} {cleaned:>15.1f}", flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        shutil.rmtree(tmp, ignore_errors=True)  # the written map and the ROS logs
    summary = {"cycles": len(rows), "rss_start_mib": round(start, 1),
               "rss_cleaned_first_mib": rows[0]["rss_cleaned_mib"] if rows else None,
               "rss_cleaned_last_mib": rows[-1]["rss_cleaned_mib"] if rows else None,
               "rss_configured_max_mib": max((r["rss_configured_mib"] for r in rows),
                                             default=None),
               "activate": args.activate}
    if len(rows) >= 3:  # least-squares slope of the cleaned-up RSS (a leak shows as a trend)
        xs = [r["cycle"] for r in rows]
        ys = [r["rss_cleaned_mib"] for r in rows]
        mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
        slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
        summary["rss_cleaned_slope_mib_per_cycle"] = round(slope, 2)
        summary["rss_cleaned_range_mib"] = [min(ys), max(ys)]
    print(json.dumps(summary))
    return 0


def main(argv=None) -> int:
    return run_main("node_lifecycle_rss", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
