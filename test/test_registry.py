"""The reader registry (data/registry.py): each reader detected from a minimal folder, the
detection order where formats overlap, and one clear error for what no reader recognises."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from acesel_ros.cli import evaluate, export
from acesel_ros.core.errors import InputError
from acesel_ros.data.reader_protocol import ReadOptions
from acesel_ros.data.registry import READERS, find_reader, read_frames


def touch(path: Path, text: str = "") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def ace(p: Path) -> Path:
    (p / "rgb").mkdir(parents=True)
    return p


def nerf(p: Path) -> Path:
    touch(p / "transforms.json", "{}")
    return p


def llff(p: Path) -> Path:
    touch(p / "poses_bounds.npy")
    return p


def colmap(p: Path) -> Path:
    touch(p / "cameras.txt")
    touch(p / "images.txt")
    return p


def rosbag2(p: Path) -> Path:
    touch(p / "metadata.yaml")
    return p


def ace_scene(p: Path) -> Path:
    ace(p / "train")
    return p


def train_and_test(p: Path) -> Path:
    (p / "train").mkdir(parents=True)
    (p / "test").mkdir()
    return p


def nerf_synthetic(p: Path) -> Path:
    """train/ and test/ image folders beside transforms_SPLIT.json (no rgb/)."""
    train_and_test(p)
    touch(p / "transforms_train.json", "{}")
    return p


def colmap_sparse0(p: Path) -> Path:
    colmap(p / "sparse" / "0")
    return p


def colmap_sparse(p: Path) -> Path:
    colmap(p / "sparse")
    return p


def colmap_binary(p: Path) -> Path:
    touch(p / "sparse" / "0" / "cameras.bin")
    return p


def file_with(suffix: str, text: str = ""):
    def make(p: Path) -> Path:
        return touch(p.with_suffix(suffix), text)
    make.__name__ = f"file{suffix}"
    return make


MINIMAL = {
    "bag": [rosbag2, file_with(".mcap"), file_with(".db3"), file_with(".bag")],
    "nerf": [nerf, nerf_synthetic, file_with(".json", "{}")],
    "llff": [llff],
    "ace": [ace, ace_scene, train_and_test],
    "colmap": [colmap, colmap_sparse0, colmap_sparse, colmap_binary],
}


def test_names_and_order():
    assert [r.name for r in READERS] == ["bag", "nerf", "llff", "ace", "colmap"]


@pytest.mark.parametrize("name,make", [(n, m) for n, makers in MINIMAL.items() for m in makers],
                         ids=[f"{n}-{m.__name__}" for n, makers in MINIMAL.items()
                              for m in makers])
def test_each_reader_detected_from_a_minimal_input(tmp_path, name, make):
    assert find_reader(make(tmp_path / "in")).name == name


def both(*makers):
    def make(p: Path) -> Path:
        for m in makers:
            m(p)
        return p
    return make


@pytest.mark.parametrize("make,expected", [
    (both(nerf, llff), "nerf"),            # both captures: NeRF first
    (both(ace, nerf), "ace"),              # an ACE export inside a capture folder
    (both(ace, llff), "ace"),
    (both(nerf, colmap_binary), "nerf"),   # captures keep the COLMAP model they came from
    (both(llff, colmap_sparse0), "llff"),
    (both(ace, colmap), "ace"),
    (nerf_synthetic, "nerf"),              # train/ + test/ without rgb/: not an ACE SCENE
    (both(ace, rosbag2), "bag"),
], ids=["nerf+llff", "ace+nerf", "ace+llff", "nerf+colmap", "llff+colmap", "ace+colmap",
        "nerf-synthetic", "bag+ace"])
def test_detection_order_where_formats_overlap(tmp_path, make, expected):
    assert find_reader(make(tmp_path / "in")).name == expected


def test_split_decides_between_ace_scene_and_capture(tmp_path):
    p = ace(tmp_path / "S" / "train").parent
    touch(p / "transforms_test.json", "{}")
    assert find_reader(p, ReadOptions(split="train")).name == "ace"
    assert find_reader(p, ReadOptions(split="test")).name == "nerf"


def test_unknown_folder_one_error_naming_the_path(tmp_path):
    (tmp_path / "nothing").mkdir()
    touch(tmp_path / "nothing" / "notes.txt")
    with pytest.raises(InputError) as e:
        read_frames(tmp_path / "nothing", ReadOptions(split="test"))
    msg = str(e.value)
    assert msg.startswith(f"{tmp_path / 'nothing'}: not a dataset or a bag") and "\n" not in msg
    for part in ("metadata.yaml", "transforms.json", "transforms_test.json", "poses_bounds.npy",
                 "rgb/", "test/rgb/", "cameras.txt + images.txt"):
        assert part in msg
    with pytest.raises(InputError, match=r"image\.png: not a dataset or a bag"):
        read_frames(touch(tmp_path / "image.png"))
    with pytest.raises(InputError, match=r"missing: no such file or folder"):
        find_reader(tmp_path / "missing")


def test_first_detecting_reader_wins_and_reads(tmp_path):
    class Fake:
        def __init__(self, name, hit):
            self.name, self.hit, self.read_paths = name, hit, []

        def looks_for(self, options):
            return f"{self.name} things"

        def detect(self, path, options):
            return self.hit

        def read(self, path, options):
            self.read_paths.append(path)
            return [self.name]

    a, b, c = Fake("a", False), Fake("b", True), Fake("c", True)
    assert read_frames(tmp_path, readers=(a, b, c)) == ["b"]
    assert b.read_paths == [tmp_path] and c.read_paths == []
    with pytest.raises(InputError, match="looked for a things, c things"):
        find_reader(tmp_path, readers=(a, Fake("c", False)))


def test_reader_errors_name_the_file_without_flags(tmp_path):
    colmap_binary(tmp_path / "m")
    with pytest.raises(InputError, match=r"sparse/0/images\.bin: not found"):
        read_frames(tmp_path / "m")
    bag = rosbag2(tmp_path / "b")
    with pytest.raises(InputError) as e:
        read_frames(bag)  # a bag needs topics, which only ReadOptions.bag gives
    assert str(e.value).startswith(f"{bag}: ") and "--" not in str(e.value)


@pytest.mark.parametrize("cli", [export, evaluate])
def test_commands_refuse_unknown_input_in_one_line(tmp_path, capsys, cli):
    (tmp_path / "nothing").mkdir()
    argv = ([str(tmp_path / "nothing"), "-o", str(tmp_path / "out")] if cli is export
            else ["--map", str(tmp_path / "no.acesel"), str(tmp_path / "nothing")])
    rc = cli.main(argv)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err, err
    assert f"{tmp_path / 'nothing'}: not a dataset or a bag" in err


def test_evaluate_reads_a_bag_through_the_registry(tmp_path):
    """acesel-evaluate takes the bag flags and reads a bag like acesel-map does."""
    from acesel_ros.cli import input_args
    from bag_fixtures import tiny_scene, write_scene_bag

    scene = tiny_scene(n=3)
    bag = write_scene_bag(tmp_path / "b", "mcap", scene)
    args = evaluate.build_parser().parse_args(
        ["--map", "m", str(bag), "--image-topic", "/camera/image_raw", "--tf-parent", "map",
         "--tf-child", "camera_optical"])
    frames = input_args.read_input(args.folder, args, "test", show_summary=False, progress=False)
    assert len(frames) == 3
    assert max(np.abs(f.pose - T).max() for f, T in zip(frames, scene.cameras)) < 1e-6
    with pytest.raises(InputError, match=r"bag options given \(--image-topic\), but this is not "
                                         "a bag"):
        a = evaluate.build_parser().parse_args(["--map", "m", str(ace(tmp_path / "A")),
                                                "--image-topic", "/x"])
        input_args.read_input(a.folder, a, "test")
