"""SMPL-H joints from synthetic model files and AMASS-style sequences."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from amass_synth import model_arrays, rest_joints, walking_poses, write_body_models, write_sequence, write_shape_only
from scipy.sparse import csc_matrix
from scipy.spatial.transform import Rotation

from mgpt.data.amass import (
    SMPLH_PARENTS,
    BodyModelBank,
    BodyModelInvalid,
    BodyModelMissing,
    load_body_model,
    read_amass_file,
    rodrigues,
)
from mgpt.data.amass.reader import AmassSequence
from mgpt.data.records import Rejected


@pytest.fixture()
def bank(tmp_path):
    return BodyModelBank(write_body_models(tmp_path / "body_models"))


def test_rodrigues_matches_scipy_including_zero_angle():
    rng = np.random.default_rng(0)
    vectors = np.concatenate([rng.normal(0, 1.5, (20, 3)), np.zeros((1, 3)), np.full((1, 3), 1e-12)])
    np.testing.assert_allclose(rodrigues(vectors), Rotation.from_rotvec(vectors).as_matrix(), atol=1e-12)


def test_rest_joints_are_regressed_from_the_shaped_template(tmp_path):
    arrays = model_arrays(seed=3)
    np.savez(tmp_path / "model.npz", **arrays)
    model = load_body_model(tmp_path / "model.npz")
    betas = np.linspace(-2, 2, 16)
    shaped = arrays["v_template"] + arrays["shapedirs"][..., :10] @ betas[:10]  # first 10 betas only
    np.testing.assert_allclose(model.rest_joints(betas), arrays["J_regressor"] @ shaped, atol=1e-12)
    assert model.parents == SMPLH_PARENTS


def test_zero_pose_gives_the_rest_joints_y_up(tmp_path, bank):
    path = tmp_path / "zero.npz"
    betas = np.full(16, 0.5)
    np.savez(
        path,
        poses=np.zeros((40, 156)),
        trans=np.zeros((40, 3)),
        betas=betas,
        gender=np.array("female"),
        mocap_framerate=np.array(20.0),
    )
    seq = read_amass_file(path, bank)
    rest = bank.get("female").rest_joints(betas)[:22]
    assert seq.gender == "female" and seq.joints.shape == (40, 22, 3)
    np.testing.assert_allclose(seq.joints, np.broadcast_to(rest[:, [0, 2, 1]], (40, 22, 3)), atol=1e-6)


def test_forward_kinematics_keeps_bone_lengths_and_moves_only_descendants(bank):
    model = bank.get("male")
    rng = np.random.default_rng(1)
    poses = rng.normal(0, 0.8, (7, 156))
    posed = model.joints(poses, np.zeros((7, 3)))
    rest = model.rest_joints()
    children = np.arange(1, 52)
    parents = np.array(SMPLH_PARENTS[1:])
    np.testing.assert_allclose(
        np.linalg.norm(posed[:, children] - posed[:, parents], axis=-1),
        np.broadcast_to(np.linalg.norm(rest[children] - rest[parents], axis=-1), (7, 51)),
        atol=1e-10,
    )
    # bending the left knee (4) by 90 deg about x turns the ankle (7) around the knee, nothing else
    knee = np.zeros((1, 156))
    knee[0, 12] = np.pi / 2
    bent = model.joints(knee, np.zeros((1, 3)))[0]
    expected_ankle = rest[4] + Rotation.from_rotvec([np.pi / 2, 0, 0]).apply(rest[7] - rest[4])
    np.testing.assert_allclose(bent[7], expected_ankle, atol=1e-12)
    moved = np.flatnonzero(np.abs(bent - rest).max(-1) > 1e-12)
    assert set(moved) == {7, 10}


def test_hand_poses_do_not_move_body_joints(bank):
    model = bank.get("male")
    poses, trans = walking_poses(10, 20.0)
    other = poses.copy()
    other[:, 66:] += 1.0
    np.testing.assert_allclose(model.joints(poses, trans)[:, :22], model.joints(other, trans)[:, :22], atol=1e-12)


@pytest.mark.parametrize(("fps", "frames", "expected"), [(120.0, 600, 100), (100.0, 503, 101), (59.94, 11, 6)])
def test_downsampling_to_20fps_by_the_integer_stride(tmp_path, bank, fps, frames, expected):
    seq = read_amass_file(write_sequence(tmp_path / "s.npz", frames=frames, fps=fps), bank)
    assert isinstance(seq, AmassSequence)
    assert seq.fps == 20.0 and seq.stride == int(fps / 20) and seq.joints.shape == (expected, 22, 3)
    full = bank.get("male").joints(*walking_poses(frames, fps))
    np.testing.assert_allclose(seq.joints[3], full[3 * seq.stride, :22][:, [0, 2, 1]], atol=1e-5)


def test_output_is_y_up_and_a_turn_about_amass_z_becomes_a_turn_about_y(tmp_path, bank):
    angle = 0.7
    straight = read_amass_file(write_sequence(tmp_path / "a.npz", frames=60, fps=60.0), bank)
    turned = read_amass_file(write_sequence(tmp_path / "b.npz", frames=60, fps=60.0, spin_about_z=angle), bank)
    # standing body: the head is far above the feet along Y
    assert (straight.joints[:, 15, 1] - straight.joints[:, 10, 1]).min() > 1.0
    root = straight.joints[:, :1]
    rel_a, rel_b = straight.joints - root, turned.joints - turned.joints[:, :1]
    # (x, y, z) -> (x, z, y) is a reflection, so +angle about Z shows as -angle about Y
    np.testing.assert_allclose(
        rel_b, Rotation.from_euler("y", -angle).apply(rel_a.reshape(-1, 3)).reshape(rel_a.shape), atol=1e-5
    )


def test_file_without_poses_is_rejected_not_fatal(tmp_path, bank):
    result = read_amass_file(write_shape_only(tmp_path / "shape.npz"), bank, root=tmp_path)
    assert isinstance(result, Rejected) and result.reason == "no_pose_data" and result.id == "shape.npz"
    (tmp_path / "broken.npz").write_bytes(b"not a zip")
    assert read_amass_file(tmp_path / "broken.npz", bank).reason == "unreadable"


def test_missing_body_model_names_the_file_to_put_in_place(tmp_path):
    write_body_models(tmp_path / "bm", genders=("male",))
    path = write_sequence(tmp_path / "f.npz", frames=12, fps=60.0, gender="female")
    with pytest.raises(BodyModelMissing) as err:
        read_amass_file(path, BodyModelBank(tmp_path / "bm"))
    assert str((tmp_path / "bm" / "smplh" / "female" / "model.npz").resolve()) in str(err.value)


def test_pickled_model_loads_through_the_restricted_unpickler(tmp_path):
    arrays = model_arrays(seed=5)
    with_sparse = {**arrays, "J_regressor": csc_matrix(arrays["J_regressor"])}
    (tmp_path / "model.pkl").write_bytes(pickle.dumps(with_sparse, protocol=2))
    np.savez(tmp_path / "model.npz", **arrays)
    np.testing.assert_allclose(
        load_body_model(tmp_path / "model.pkl").joint_template, load_body_model(tmp_path / "model.npz").joint_template
    )
    np.testing.assert_allclose(load_body_model(tmp_path / "model.pkl").joint_template, rest_joints(), atol=1e-12)


class _RunsCode:
    def __reduce__(self):
        import os

        return (os.getcwd, ())


def test_pickle_that_would_run_code_is_refused(tmp_path):
    (tmp_path / "model.pkl").write_bytes(pickle.dumps({**model_arrays(), "evil": _RunsCode()}, protocol=2))
    with pytest.raises(BodyModelInvalid, match="not allowed"):
        load_body_model(tmp_path / "model.pkl")


def test_npz_model_needing_pickle_is_refused(tmp_path):
    arrays = model_arrays()
    np.savez(tmp_path / "model.npz", **{**arrays, "v_template": np.array([arrays["v_template"]], dtype=object)})
    with pytest.raises(BodyModelInvalid, match="without pickle"):
        load_body_model(tmp_path / "model.npz")
