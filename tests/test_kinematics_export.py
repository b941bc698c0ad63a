"""The MJCF and URDF exports put the flange and TCP where the pinocchio model does."""
import mujoco
import numpy as np
import pinocchio as pin

from gpdap.kinematics import JOINT_LIMITS, JOINT_NAMES, forward_kinematics
from gpdap.kinematics.export import export_mjcf, export_urdf

QS = np.random.default_rng(11).uniform(*JOINT_LIMITS, size=(100, 6))


def test_mjcf_sites_match_pinocchio_fk():
    m = mujoco.MjModel.from_xml_string(export_mjcf())
    d = mujoco.MjData(m)
    adr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in JOINT_NAMES]
    sites = {f: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f) for f in ("flange", "tcp")}
    for q in QS:
        d.qpos[:] = 0.0
        d.qpos[adr] = q
        mujoco.mj_kinematics(m, d)
        for frame, sid in sites.items():
            T = forward_kinematics(q, frame)
            np.testing.assert_allclose(d.site_xpos[sid], T[:3, 3], atol=1e-6)
            np.testing.assert_allclose(d.site_xmat[sid].reshape(3, 3), T[:3, :3], atol=1e-6)


def test_mjcf_joint_ranges_are_the_sdk_limits():
    m = mujoco.MjModel.from_xml_string(export_mjcf())
    for i, n in enumerate(JOINT_NAMES):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
        np.testing.assert_allclose(m.jnt_range[j], [JOINT_LIMITS[0][i], JOINT_LIMITS[1][i]], atol=1e-5)


def test_urdf_frames_match_pinocchio_fk():
    model = pin.buildModelFromXML(export_urdf())
    data = model.createData()
    fid = {"flange": model.getFrameId("link6"), "tcp": model.getFrameId("tcp")}
    idx = [model.joints[model.getJointId(n)].idx_q for n in JOINT_NAMES]
    np.testing.assert_allclose(model.lowerPositionLimit[idx], JOINT_LIMITS[0], atol=1e-5)
    np.testing.assert_allclose(model.upperPositionLimit[idx], JOINT_LIMITS[1], atol=1e-5)
    for q in QS:
        x = pin.neutral(model)
        x[idx] = q
        pin.framesForwardKinematics(model, data, x)
        for frame, f in fid.items():
            np.testing.assert_allclose(data.oMf[f].homogeneous, forward_kinematics(q, frame), atol=1e-6)
