"""Trajectory readers, association and Umeyama alignment; evo as the oracle on real data."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gpnoise import InputError
from gpnoise.data import (
    DuplicateTimestampWarning,
    associate,
    find_dataset,
    fr1_xyz_error,
    position_error,
    read_trajectory,
    umeyama,
)
from gpnoise.data.trajectory import Trajectory, read_tum

DATA = find_dataset()


def random_poses(rng, size=50):
    t = np.cumsum(rng.uniform(0.02, 0.05, size))
    position = np.cumsum(rng.normal(scale=0.01, size=(size, 3)), axis=0)
    orientation = Rotation.random(size, random_state=1).as_quat()
    return t, position, orientation


def test_tum_reader_with_comments_and_duplicates(tmp_path, rng):
    t, p, q = random_poses(rng, 6)
    lines = ["# a comment", *(" ".join(f"{x:.9f}" for x in (t[i], *p[i], *q[i])) for i in range(6))]
    lines.insert(3, lines[2])  # a repeated timestamp, as real estimates have
    path = tmp_path / "est.txt"
    path.write_text("\n".join(lines) + "\n")
    with pytest.warns(DuplicateTimestampWarning, match="dropped 1 poses with repeated timestamps"):
        traj = read_trajectory(path, "tum")
    np.testing.assert_allclose(traj.t, t, atol=1e-9)
    np.testing.assert_allclose(traj.position, p, atol=1e-9)
    np.testing.assert_allclose(traj.orientation, q, atol=1e-9)


def test_kitti_reader_with_times_file(tmp_path, rng):
    t, p, q = random_poses(rng, 5)
    matrices = np.concatenate([Rotation.from_quat(q).as_matrix(), p[:, :, None]], axis=2).reshape(5, 12)
    (tmp_path / "poses.txt").write_text("\n".join(" ".join(f"{x:.12e}" for x in row) for row in matrices))
    (tmp_path / "times.txt").write_text("\n".join(f"{x:.9f}" for x in t))
    traj = read_trajectory(tmp_path / "poses.txt", "kitti", times=tmp_path / "times.txt")
    np.testing.assert_allclose(traj.position, p, atol=1e-12)
    np.testing.assert_allclose(
        Rotation.from_quat(traj.orientation).as_matrix(), Rotation.from_quat(q).as_matrix(), atol=1e-9
    )
    np.testing.assert_allclose(read_trajectory(tmp_path / "poses.txt", "kitti").t, np.arange(5.0))
    (tmp_path / "short.txt").write_text("0\n1\n")
    with pytest.raises(InputError, match="2 times for 5 poses"):
        read_trajectory(tmp_path / "poses.txt", "kitti", times=tmp_path / "short.txt")


def test_euroc_reader_nanoseconds_and_wxyz(tmp_path, rng):
    t, p, q = random_poses(rng, 4)
    header = "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v_x"
    rows = [
        ",".join([str(round(t[i] * 1e9)), *map(str, p[i]), str(q[i, 3]), *map(str, q[i, :3]), "0.1"]) for i in range(4)
    ]
    (tmp_path / "data.csv").write_text("\n".join([header, *rows]))
    traj = read_trajectory(tmp_path / "data.csv", "euroc")
    np.testing.assert_allclose(traj.t, t, atol=1e-9)
    np.testing.assert_allclose(traj.orientation, q, atol=1e-12)


def test_csv_reader(tmp_path):
    (tmp_path / "a.csv").write_text("t,x,y,z\n0,1,2,3\n1,4,5,6\n")
    traj = read_trajectory(tmp_path / "a.csv", "csv")
    np.testing.assert_array_equal(traj.position, [[1, 2, 3], [4, 5, 6]])
    assert traj.orientation is None


@pytest.mark.parametrize(
    ("fmt", "text", "message"),
    [
        ("tum", "", "no poses found"),
        ("tum", "1 2 3\n", ":1: expected 8 values, got 3"),
        ("tum", "0 0 0 0 0 0 0 1\n1 0 0 x 0 0 0 1\n", ":2: not a number: 'x'"),
        ("tum", "1 0 0 0 0 0 0 1\n0 0 0 0 0 0 0 1\n", "timestamps must not decrease"),
        ("tum", "\x00\x01garbage\x02 \xff", "not a text file"),
        ("kitti", "1 0 0 0 0 1 0 0 0 0 1\n", ":1: expected 12 values, got 11"),
        ("euroc", "#h\n1,2,3\n", ":2: expected at least 8 values, got 3"),
        ("csv", "a,b\n1,2\n", "header lacks column"),
    ],
)
def test_malformed_trajectories_are_one_line_errors_naming_file_and_line(tmp_path, fmt, text, message):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as caught:
        read_trajectory(path, fmt)
    assert str(path) in str(caught.value) and "\n" not in str(caught.value)


def test_missing_file_and_unknown_format(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_trajectory(tmp_path / "nope.txt")
    with pytest.raises(InputError, match="format: expected one of tum, kitti, euroc, csv"):
        read_trajectory(tmp_path / "nope.txt", "bag")


def test_umeyama_recovers_a_similarity_transform(rng):
    source = rng.normal(size=(40, 3))
    rotation = Rotation.random(random_state=3).as_matrix()
    translation, scale = np.array([0.3, -1.0, 2.0]), 1.7
    target = scale * source @ rotation.T + translation
    for with_scale, expected_scale in ((True, scale), (False, 1.0)):
        r, p, s = umeyama(source, target if with_scale else source @ rotation.T + translation, with_scale)
        np.testing.assert_allclose(r, rotation, atol=1e-12)
        np.testing.assert_allclose(p, translation, atol=1e-12)
        assert s == pytest.approx(expected_scale, rel=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_association_is_nearest_within_max_dt_and_one_to_one():
    reference = np.array([0.0, 0.01, 0.02, 0.03, 0.50])
    estimate = np.array([0.004, 0.006, 0.029, 0.2, 0.51])
    i, j = associate(estimate, reference, max_dt=0.02)
    assert list(zip(i, j, strict=True)) == [(0, 0), (1, 1), (2, 3), (4, 4)]  # 0.2 has no reference within 0.02
    # 0.003 and 0.008 both have reference 0.0 nearest: it is used once, by the closer estimate.
    i, j = associate(np.array([0.003, 0.008, 0.099]), np.array([0.0, 0.1]), max_dt=0.02)
    assert list(zip(i, j, strict=True)) == [(0, 0), (2, 1)]
    with pytest.raises(InputError, match="max_dt: expected a positive number"):
        associate(estimate, reference, max_dt=0.0)


def test_too_few_pairs_is_a_clear_error(rng):
    t, p, q = random_poses(rng, 20)
    far = Trajectory(t + 100.0, p, q)
    with pytest.raises(InputError, match="only 0 estimate poses lie within max_dt"):
        position_error(far, Trajectory(t, p, q))


def test_fr1_xyz_error_matches_evo():
    sync = pytest.importorskip("evo.core.sync")
    file_interface = pytest.importorskip("evo.tools.file_interface")
    import copy

    reference = file_interface.read_tum_trajectory_file(str(DATA / "groundtruth.txt"))
    estimate = file_interface.read_tum_trajectory_file(str(DATA / "rgbdslam.txt"))
    ref_sync, est_sync = sync.associate_trajectories(reference, estimate, max_diff=0.02)
    for align, correct_scale in (("se3", False), ("sim3", True)):
        aligned = copy.deepcopy(est_sync)
        aligned.align(ref_sync, correct_scale=correct_scale)
        ours = position_error(read_tum(DATA / "rgbdslam.txt"), read_tum(DATA / "groundtruth.txt"), align=align)
        np.testing.assert_allclose(ours.t, est_sync.timestamps, atol=0)
        np.testing.assert_allclose(ours.error, aligned.positions_xyz - ref_sync.positions_xyz, atol=1e-12)


def test_fr1_xyz_error_series():
    series = fr1_xyz_error()
    assert series.error.shape == (786, 3)
    assert series.t[0] == 0.0
    rmse = float(np.sqrt(np.mean(np.sum(series.error**2, axis=1))))
    assert rmse == pytest.approx(0.013473, abs=1e-6)  # evo's ATE RMSE for this pair of files


def test_dataset_path_that_is_wrong_says_so(tmp_path):
    with pytest.raises(InputError, match="no tum_fr1_xyz dataset here"):
        fr1_xyz_error(tmp_path)


def test_alignment_fitted_on_the_first_part_only(rng):
    """align_fraction: the alignment sees the training part only; the rest does not leak into it."""
    t, position, orientation = random_poses(rng, 60)
    rotation = Rotation.from_euler("xyz", [0.1, -0.2, 0.3]).as_matrix()
    estimate_position = position @ rotation.T + np.array([1.0, 2.0, -0.5])
    estimate_position[30:] += 0.05  # a later offset that a whole-sequence alignment would absorb
    estimate, reference = Trajectory(t, estimate_position, orientation), Trajectory(t, position, orientation)
    first_half = position_error(estimate, reference, align_fraction=0.5)
    np.testing.assert_allclose(first_half.error[:30], 0.0, atol=1e-12)
    # the aligned second half is off by the offset rotated back: R^T (0.05, 0.05, 0.05)
    np.testing.assert_allclose(first_half.error[30:], np.tile(rotation.T @ np.full(3, 0.05), (30, 1)), atol=1e-12)
    whole = position_error(estimate, reference)
    assert np.abs(whole.error[:30]).max() > 1e-3  # the whole-sequence fit bends the first half
    with pytest.raises(InputError, match=r"align_fraction: expected a number in \(0, 1\]"):
        position_error(estimate, reference, align_fraction=0.0)
