import numpy as np
import pytest

from rwref.data.pointcloud import (read_labelled_points, read_lidar_bin, read_lidarseg_bin,
                                   write_lidar_bin, write_lidarseg_bin)


def test_roundtrip_exact(tmp_path, rng):
    pts = rng.normal(size=(123, 5)).astype(np.float32)
    labels = rng.integers(0, 32, 123).astype(np.uint8)
    write_lidar_bin(tmp_path / "a.pcd.bin", pts)
    write_lidarseg_bin(tmp_path / "a_lidarseg.bin", labels, num_points=123)
    assert (tmp_path / "a.pcd.bin").stat().st_size == 123 * 20
    assert (tmp_path / "a_lidarseg.bin").stat().st_size == 123
    p2, l2 = read_labelled_points(tmp_path / "a.pcd.bin", tmp_path / "a_lidarseg.bin")
    assert p2.dtype == np.float32 and p2.shape == (123, 5)
    np.testing.assert_array_equal(p2, pts)
    np.testing.assert_array_equal(l2, labels)


def test_layout_is_raw_little_endian_float32(tmp_path):
    # what the devkit does: np.fromfile(float32).reshape(-1, 5)
    pts = np.arange(10, dtype=np.float32).reshape(2, 5)
    write_lidar_bin(tmp_path / "b.pcd.bin", pts)
    raw = np.fromfile(tmp_path / "b.pcd.bin", dtype="<f4")
    np.testing.assert_array_equal(raw, np.arange(10))


def test_float64_points_are_stored_as_float32(tmp_path):
    write_lidar_bin(tmp_path / "c.pcd.bin", np.full((3, 5), 0.1))
    np.testing.assert_array_equal(read_lidar_bin(tmp_path / "c.pcd.bin"), np.float32(0.1))


def test_size_not_multiple_of_20_names_file(tmp_path):
    path = tmp_path / "trunc.pcd.bin"
    path.write_bytes(b"\0" * 44)
    with pytest.raises(ValueError, match="trunc.pcd.bin.*44 bytes.*multiple of 20"):
        read_lidar_bin(path)


def test_count_mismatch(tmp_path):
    write_lidar_bin(tmp_path / "p.pcd.bin", np.zeros((4, 5), np.float32))
    write_lidarseg_bin(tmp_path / "l.bin", np.zeros(5, np.uint8))
    with pytest.raises(ValueError, match="l.bin.*5 labels.*4 points"):
        read_labelled_points(tmp_path / "p.pcd.bin", tmp_path / "l.bin")
    with pytest.raises(ValueError, match="5 labels for 4 points"):
        write_lidarseg_bin(tmp_path / "m.bin", np.zeros(5, np.uint8), num_points=4)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pcd.bin"):
        read_lidar_bin(tmp_path / "nope.pcd.bin")
    with pytest.raises(FileNotFoundError, match="lidarseg"):
        read_lidarseg_bin(tmp_path / "nope.bin")


def test_bad_arrays(tmp_path):
    with pytest.raises(ValueError, match="points"):
        write_lidar_bin(tmp_path / "x", np.zeros((3, 4), np.float32))
    bad = np.zeros((3, 5), np.float32)
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        write_lidar_bin(tmp_path / "x", bad)
    with pytest.raises(TypeError, match="integer"):
        write_lidarseg_bin(tmp_path / "y", np.zeros(3, np.float32))
    with pytest.raises(ValueError, match=r"\[0, 255\]"):
        write_lidarseg_bin(tmp_path / "y", np.array([1, 300]))
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
