"""Configurations rebuilt from a capture's rows (pipeline/core/gait_events.py), against values
set by hand on the phantom's model."""
import numpy as np
import pandas as pd
import pytest

from pipeline.body import human
from pipeline.core import gait_events, phantom


@pytest.fixture(scope="module")
def model():
    return human.build_model(phantom.phantom_body(1.75, 75.0))


def _rows(model, frames):
    """(pose rows, angle rows, expected Q): every DOF at 0.01 rad a frame plus 0.001 rad its
    index, the base at (frame, 2 frame, 3 frame) m and turned by 0.1 rad a frame about z."""
    dofs = [(j.name, d.dof, d.name) for j in human.load_definition().joints.values() for d in j.dofs
            if model.existJointName(d.name)]
    half = 0.05 * frames
    pose = pd.DataFrame({"frame": frames, "x_m": 1.0 * frames, "y_m": 2.0 * frames, "z_m": 3.0 * frames,
                         "qx": 0.0, "qy": 0.0, "qz": np.sin(half), "qw": np.cos(half)})
    angles = pd.DataFrame([{"frame": f, "joint": joint, "dof": dof, "angle_rad": 0.01 * f + 0.001 * k}
                           for f in frames for k, (joint, dof, _) in enumerate(dofs)])
    order = np.sort(frames)
    Q = np.tile(np.zeros(model.nq), (len(order), 1))
    Q[:, :7] = np.column_stack([order, 2.0 * order, 3.0 * order, 0 * order, 0 * order, np.sin(0.05 * order),
                                np.cos(0.05 * order)])
    for k, (_, _, name) in enumerate(dofs):
        Q[:, model.joints[model.getJointId(name)].idx_q] = 0.01 * order + 0.001 * k
    return pose, angles, Q


def test_rows_in_any_order_go_to_their_frame_and_coordinate(model):
    """Shuffled rows, a pelvis row and a joint the model lacks: each angle at its frame's row
    (frames sorted) and its coordinate; the pelvis and the unknown joint change nothing."""
    frames = np.array([4, 1, 3, 2, 5])
    pose, angles, Q = _rows(model, frames)
    # the pelvis is the pose's: its rows are no coordinate's, even two at one frame
    extra = pd.DataFrame({"frame": [1, 1, 2], "joint": ["pelvis", "pelvis", "tail"], "dof": ["tilt", "tilt", "flexion"],
                          "angle_rad": [9.0, 8.0, 9.0]})
    rng = np.random.default_rng(3)
    shuffled = pd.concat([angles, extra]).iloc[rng.permutation(len(angles) + 3)]
    f, got = gait_events.configurations_from_tables(model, shuffled, pose.iloc[rng.permutation(len(pose))])
    assert list(f) == [1, 2, 3, 4, 5]
    assert np.array_equal(got, Q)


def test_a_frame_without_a_row_is_nan_and_a_frame_twice_gets_both(model):
    """A DOF's row missing at one frame is NaN there alone; a pose frame that appears twice gets
    its angles on both of its rows; an angle at a frame the pose lacks is dropped."""
    pose, angles, Q = _rows(model, np.arange(1, 6))
    gone = (angles["frame"] == 4) & (angles["joint"] == "knee_l")
    late = angles[angles["frame"] == 5].assign(frame=9, angle_rad=9.0)
    f, got = gait_events.configurations_from_tables(model, pd.concat([angles[~gone], late]),
                                                    pd.concat([pose, pose.iloc[[1]]]))
    knee = model.joints[model.getJointId("knee_l_flexion")].idx_q
    assert list(f) == [1, 2, 2, 3, 4, 5]
    assert np.isnan(got[4, knee]) and np.isnan(got).sum() == 1
    assert np.array_equal(got[1], got[2]) and np.array_equal(got[[0, 1, 3, 5]], Q[[0, 1, 2, 4]])


def test_two_rows_of_one_coordinate_at_a_frame_are_an_error(model):
    pose, angles, _ = _rows(model, np.arange(1, 4))
    with pytest.raises(ValueError, match="two rows of one coordinate"):
        gait_events.configurations_from_tables(model, pd.concat([angles, angles.iloc[[5]]]), pose)


def test_rows_without_a_dof_name_the_joint_itself(model):
    """robot_trajectories' rows: ``joint`` is the model's joint name, no ``dof`` column."""
    pose, angles, Q = _rows(model, np.arange(1, 4))
    robot = angles.assign(joint=angles["joint"] + "_" + angles["dof"]).drop(columns="dof")
    _, got = gait_events.configurations_from_tables(model, robot, pose)
    assert np.array_equal(got, Q)
