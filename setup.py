"""Packaging for acesel_ros: one file serves both `pip install` and `colcon build` (ament_python).

Commands on PATH after `pip install`: only the `acesel-*` console scripts.
The lab (synthetic scenes, pretraining, benchmarks, demo, diagnostics) is the separate
distribution `acesel-lab` in lab/, never part of this one: the `lab` extra installs it
(`pip install -e ".[lab]"`); developers and CI install both editable, with Ray for sites
(`pip install -e ".[test,site]" -e ./lab`).
The short ROS names (`map`, `localize`, `evaluate`, `localizer`) are added only when colcon
builds the package (`setup.py install --install-scripts $base/lib/acesel_ros` or
`setup.py develop`, which honours setup.cfg's script_dir), so they land in `lib/acesel_ros/`,
where `ros2 run acesel_ros NAME` looks, and never in a virtual environment's `bin/`.
"""
import re
import sys
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "acesel_ros"
HERE = Path(__file__).resolve().parent

COMMANDS = [  # console scripts for every install
    "acesel-map = acesel_ros.cli.map:main",
    "acesel-localize = acesel_ros.cli.localize:main",
    "acesel-evaluate = acesel_ros.cli.evaluate:main",
    "acesel-export = acesel_ros.cli.export:main",
    "acesel-align = acesel_ros.cli.align:main",
    "acesel-localizer = acesel_ros.ros.localizer_node:main",
]
ROS_EXECUTABLES = [  # `ros2 run acesel_ros NAME`; colcon builds only
    "map = acesel_ros.cli.map:main",
    "localize = acesel_ros.cli.localize:main",
    "evaluate = acesel_ros.cli.evaluate:main",
    "localizer = acesel_ros.ros.localizer_node:main",
]

REQUIRES = [  # the one list of Python dependencies (ROS system deps: package.xml)
    "torch==2.13.0",
    "numpy",
    "opencv-python-headless",
    "safetensors",
    "rosbags",
    "tqdm",
    "matplotlib",
    "poselib",
    "faiss-cpu",  # the scene memory's index (core/scene_memory.py); exact search without it
    "ros-jazzy-rclpy[fastrtps]",
    "ros-jazzy-common-interfaces",
]
EXTRAS = {
    # setuptools: >=70.1 builds wheels by itself (packaging tests), <80 for colcon-core.
    # pytest-xdist: .ci/run spreads the suite over the machine's cores (-n auto).
    "test": ["pytest", "pytest-xdist", "colcon-common-extensions", "setuptools>=70.1,<80"],
    # sites (acesel-map --site): the cells mapped as Ray tasks; without it, --workers 0 only
    "site": ["ray==2.61.0"],
    # the lab beside the product, from this checkout's lab/ folder (a PEP 508 direct reference)
    "lab": [f"acesel-lab @ {(HERE / 'lab').as_uri()}"],
}


def _version():
    text = (HERE / PACKAGE / "__init__.py").read_text(encoding="utf-8")
    return re.search(r'^__version__ = "([^"]+)"', text, re.M).group(1)


def _builds_for_ros(argv):
    """True when scripts go to lib/acesel_ros: colcon's `install --install-scripts` or `develop`."""
    args = argv[1:]
    if "develop" in args:
        return True
    if "install" not in args:
        return False  # bdist_wheel / editable_wheel (pip), egg_info, sdist, ...
    for i, arg in enumerate(args):
        value = None
        if arg.startswith("--install-scripts="):
            value = arg.split("=", 1)[1]
        elif arg == "--install-scripts" and i + 1 < len(args):
            value = args[i + 1]
        if value is not None and value.rstrip("/").endswith(f"lib/{PACKAGE}"):
            return True
    return False


scripts = COMMANDS + (ROS_EXECUTABLES if _builds_for_ros(sys.argv) else [])

setup(
    name=PACKAGE,
    version=_version(),
    description="ROS 2 visual relocalization by scene coordinate regression (ACE) "
    "with attention + edge sampled training buffers",
    long_description=(HERE / "README.md").read_text(encoding="utf-8")
    if (HERE / "README.md").exists() else "",
    long_description_content_type="text/markdown",
    license="Apache-2.0",
    python_requires=">=3.10",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    package_data={PACKAGE: ["weights/*.safetensors"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", ["config/localizer.yaml", "config/fastdds_shm.xml"]),
        (f"share/{PACKAGE}/launch", ["launch/localizer.launch.py"]),
    ],
    install_requires=REQUIRES,
    extras_require=EXTRAS,
    zip_safe=False,
    entry_points={"console_scripts": scripts},
)
