"""Images read and resized as the authors' loader does: OpenCV decoding (exact, RGB order) and
`cv2.resize` INTER_LINEAR on the 8-bit pixels, to 720 and then to the network's input side."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from trtm_bench.data import schema
from trtm_bench.data.images import network_input, read_depth_u8, read_image, read_rgb
from trtm_bench.data.release import COLOR, INPUT, load_trtm_release
from trtm_bench.data.shards import DataError


def _depth_pattern(side: int, seed: int = 0) -> np.ndarray:
    """An 8-bit depth image with a cloth of fine detail (what antialiasing or float resizing changes)."""
    rng = np.random.default_rng(seed)
    depth = np.full((side, side), 255, np.uint8)
    lo, hi = side // 6, side - side // 6
    depth[lo:hi, lo:hi] = rng.integers(150, 200, (hi - lo, hi - lo), dtype=np.uint8)
    return depth


def _authors(depth: np.ndarray, side: int) -> np.ndarray:
    """The authors' order: cv2.resize (INTER_LINEAR) to 720, then to `side`, 8-bit, / 255."""
    at_720 = cv2.resize(depth, (720, 720), interpolation=cv2.INTER_LINEAR)
    return cv2.resize(at_720, (side, side), interpolation=cv2.INTER_LINEAR).astype(np.float32) / 255.0


def _release(root: Path, kind: str, depth: np.ndarray, color: np.ndarray | None = None) -> Path:
    folder = root / "template_square" / kind / "test"
    folder.mkdir(parents=True)
    Image.fromarray(np.stack([depth] * 3, -1)).save(folder / f"000000.{kind}_depth.png")
    if kind == "simu":
        np.savetxt(folder / "000000.simu_mesh.txt", np.zeros((441, 3)))
    else:
        rgb = color if color is not None else np.stack([depth] * 3, -1)
        Image.fromarray(rgb).save(folder / "000000.real_color.png")
    return root


def test_training_input_is_opencv_bilinear_of_the_8bit_image():
    from trtm_bench.cloth.templates import square
    from trtm_bench.model.train import batch_to_tensors

    depth = np.stack([_depth_pattern(96, 0), _depth_pattern(96, 1)])
    batch = {schema.DEPTH_U8: torch.from_numpy(depth), schema.VERTICES: torch.zeros(2, 441, 3),
             schema.CAMERA: torch.zeros(2, 4, dtype=torch.float64)}
    img, _ = batch_to_tensors(batch, 40, square())
    expected = np.stack([cv2.resize(d, (40, 40), interpolation=cv2.INTER_LINEAR) for d in depth]) / np.float32(255)
    assert img.shape == (2, 1, 40, 40) and img.dtype == torch.float32
    assert torch.equal(img[:, 0], torch.from_numpy(expected))


def test_network_input_of_a_synthetic_image_equals_cv2_resize():
    depth = _depth_pattern(552)
    got = network_input(depth[None], 224, load_px=720)
    assert torch.equal(got[0, 0], torch.from_numpy(_authors(depth, 224)))
    # without load_px: straight to the input side
    direct = cv2.resize(depth, (64, 64), interpolation=cv2.INTER_LINEAR).astype(np.float32) / 255.0
    assert torch.equal(network_input(depth[None], 64)[0, 0], torch.from_numpy(direct))
    with pytest.raises(ValueError, match="uint8"):
        network_input(depth[None].astype(np.float32), 64)


@pytest.mark.parametrize("kind, native", [("simu", 552), ("real", 720)])
def test_release_images_follow_the_authors_order(tmp_path, kind, native):
    depth = _depth_pattern(native)
    root = _release(tmp_path, kind, depth)
    # the evaluated images: one OpenCV resize from the file, at 720 (the authors' load size) or any other
    for size in (720, 96):
        sample = load_trtm_release(root, kind=kind, image_size=size)[0]
        expected = cv2.resize(depth, (size, size), interpolation=cv2.INTER_LINEAR)
        assert np.array_equal(sample[schema.DEPTH_U8].numpy(), expected)
    # the network's input: file -> 720 -> input side, whatever size the evaluated images have
    inputs = [load_trtm_release(root, kind=kind, image_size=size, input_size=128)[0][INPUT] for size in (720, 96)]
    assert inputs[0].shape == (1, 128, 128)
    assert torch.equal(inputs[0][0], torch.from_numpy(_authors(depth, 128))) and torch.equal(inputs[0], inputs[1])


def test_measured_images_and_reconstruct_inputs_follow_the_authors_order(tmp_path):
    from trtm_bench.eval.ablation import measured_images
    from trtm_bench.model.reconstruct import _load_image

    depth = _depth_pattern(720)
    root = _release(tmp_path / "rel", "real", depth)
    images = measured_images(root, 64)
    assert images.shape == (1, 1, 64, 64)
    assert torch.equal(images[0, 0], torch.from_numpy(_authors(depth, 64)))
    simu = _depth_pattern(552, seed=3)
    path = tmp_path / "000000.simu_depth.png"
    Image.fromarray(np.stack([simu] * 3, -1)).save(path)
    assert torch.equal(_load_image(path, 64)[0], torch.from_numpy(_authors(simu, 64)))


def test_colour_reads_as_rgb(tmp_path):
    # PIL writes the array in RGB order; OpenCV decodes BGR: the reader must turn it around
    rgb = np.zeros((720, 720, 3), np.uint8)
    rgb[..., 0] = 200                                   # red
    rgb[:, :360, 2] = 90                                # blue on the left half
    rgb[100:110, 100:110] = (10, 220, 30)               # a green patch
    Image.fromarray(rgb).save(tmp_path / "c.png")
    assert np.array_equal(read_rgb(tmp_path / "c.png"), rgb)
    Image.fromarray(np.concatenate([rgb, np.full((720, 720, 1), 7, np.uint8)], -1)).save(tmp_path / "a.png")
    assert np.array_equal(read_image(tmp_path / "a.png")[..., :3], rgb)
    assert np.array_equal(read_rgb(tmp_path / "a.png"), rgb)    # alpha dropped
    root = _release(tmp_path / "rel", "real", _depth_pattern(720), color=rgb)
    assert np.array_equal(load_trtm_release(root, kind="real")[0][COLOR].numpy(), rgb)


def test_sixteen_bit_depth_reads_exactly_and_is_refused_as_8bit(tmp_path):
    depth16 = (np.arange(64 * 64, dtype=np.uint32).reshape(64, 64) * 16 + 300).astype(np.uint16)
    assert cv2.imwrite(str(tmp_path / "d16.png"), depth16)
    back = read_image(tmp_path / "d16.png")
    assert back.dtype == np.uint16 and np.array_equal(back, depth16)
    with pytest.raises(DataError, match=r"d16\.png: 16-bit uint16 pixels, expected an 8-bit depth image"):
        read_depth_u8(tmp_path / "d16.png")
    # the release loader refuses a 16-bit depth image instead of reading something else from it
    folder = tmp_path / "rel" / "template_square" / "real" / "test"
    folder.mkdir(parents=True)
    assert cv2.imwrite(str(folder / "000000.real_depth.png"), np.full((720, 720), 40000, np.uint16))
    Image.fromarray(np.zeros((720, 720, 3), np.uint8)).save(folder / "000000.real_color.png")
    with pytest.raises(DataError, match=r"000000\.real_depth\.png: 16-bit"):
        load_trtm_release(tmp_path / "rel", kind="real")[0]


def test_unreadable_images_are_named(tmp_path):
    (tmp_path / "x.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match=r"x\.png: not a readable image"):
        read_rgb(tmp_path / "x.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(DataError, match=r"empty\.png: not a readable image"):
        read_depth_u8(tmp_path / "empty.png")
    with pytest.raises(DataError, match=r"missing\.png: not a readable image"):
        read_image(tmp_path / "missing.png")
    grey = np.full((8, 8), 190, np.uint8)
    Image.fromarray(grey).save(tmp_path / "g.png")
    assert np.array_equal(read_depth_u8(tmp_path / "g.png"), grey)
    assert np.array_equal(read_rgb(tmp_path / "g.png"), np.stack([grey] * 3, -1))


def test_marker_hue_on_a_band_edge_falls_in_the_band_it_starts():
    from trtm_bench.data.markers import BANDS, _in_band, rgb_to_hsv

    # (g - b) / chroma = 28 / 42 = 2/3: hue exactly 40 degrees, the first of yellow, not orange;
    # (b - r) / chroma = -23 / 30 (+ 2): exactly 74, the first of green
    pixels = np.array([[[184, 170, 142], [236, 250, 190]]], np.uint8)
    hue, sat, value, chroma = rgb_to_hsv(pixels)
    assert _in_band(hue, BANDS["yellow"])[0, 0] and not _in_band(hue, BANDS["orange"])[0, 0]
    assert _in_band(hue, BANDS["green"])[0, 1] and not _in_band(hue, BANDS["yellow"])[0, 1]
    assert np.allclose(sat[0], [42 / 184, 60 / 250], atol=1e-6)
    assert np.allclose(chroma[0], [42 / 255, 60 / 255]) and np.allclose(value[0], [184 / 255, 250 / 255])
