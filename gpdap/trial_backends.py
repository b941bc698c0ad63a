"""Where a trial's arm, camera, scene and judge come from: the mock or the real hardware.

Both hand the trial loop the same things: a connected, enabled :class:`~gpdap.drivers.piper.PiperArm`
(whose safety gate also rejects collisions with the layout's obstacles), a
:class:`~gpdap.drivers.camera.Camera`, the scene spec (dict, ``gpdap scene --json`` layout), the
camera mount ``T_flange_cam`` the perception uses, and ``metrics()``.

* ``mock``: the reset module's scene in MuJoCo; ``sim_mock.firmware.MockPiper`` on a python-can
  virtual bus driven by the real ``PiperArm`` on the simulated clock (no shortcut around the
  driver); the mock D405; ground-truth metrics (segmentation visibility, contacts, lift).
  Without ``--calib`` the perception uses the mock's true mount; with it, the file's estimate.
* ``real``: refuses to start without a valid calibration file or without the CAN interface. The
  metrics are what the hardware can tell: TCP distance to the layout's target, no visibility.
"""
from __future__ import annotations

import itertools
import os

import numpy as np

from gpdap.errors import ConfigError
from gpdap.kinematics import forward_kinematics

_channels = itertools.count()
# the mock's end pose (0x2A2-4) and per-motor high-rate (0x251-6) feedback every 5th cycle (40 Hz) on the
# simulated clock: nothing in a trial reads them, and it cuts the cycle cost (benchmarks/trials.py --slow-every)
MOCK_SLOW_EVERY = 5


def layout_obstacles(scene: dict):
    from gpdap.kinematics.collision import Obstacle

    return [Obstacle.from_box(o["center"], o["size"], float(o.get("yaw", 0.0)), name=o.get("name", f"obstacle_{i}"))
            for i, o in enumerate(scene.get("obstacles", ()))]


D405_HOUSING = (0.042, 0.042, 0.023)  # [m] the wrist camera's body (x, y in the image plane; z behind the glass)


class _Hit:
    def __init__(self, pair):
        self.colliding, self.pair, self.min_distance = True, pair, 0.0


class CameraAwareChecker:
    """The arm checker plus the wrist camera's housing (the kinematic model has no camera link): the
    housing's corners and centre must stay outside every (grown) obstacle box and above the table."""

    def __init__(self, checker, boxes, T_flange_cam, inflate: float):
        from gpdap.kinematics import forward_kinematics

        self._fk, self.checker = forward_kinematics, checker
        self.obstacles = checker.obstacles
        hx, hy, hz = 0.5 * D405_HOUSING[0], 0.5 * D405_HOUSING[1], D405_HOUSING[2]
        corners = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, 0.0)] + [[0, 0, -hz / 2]])
        T = np.asarray(T_flange_cam, float)
        self._pts_flange = corners @ T[:3, :3].T + T[:3, 3]  # (9, 3) housing points in the flange frame
        self._boxes = []
        for b in boxes:
            c, yaw = np.asarray(b["center"], float), float(b.get("yaw", 0.0))
            R = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
            self._boxes.append((b.get("name", "box"), c, R, 0.5 * np.asarray(b["size"], float) + inflate))

    def check(self, q, gripper_width=None):
        res = self.checker.check(q) if gripper_width is None else self.checker.check(q, gripper_width)
        if res.colliding:
            return res
        T = self._fk(q, "flange")
        p = self._pts_flange @ T[:3, :3].T + T[:3, 3]  # (9, 3) base
        if np.any(p[:, 2] < 0.0):
            return _Hit(("d405_housing", "table"))
        for name, c, R, half in self._boxes:
            if np.any(np.all(np.abs((p - c) @ R) <= half, axis=1)):
                return _Hit(("d405_housing", name))
        return res

    def with_obstacles(self, obstacles):  # pragma: no cover - the gate's API, unused here
        return self.checker.with_obstacles(obstacles)


def planning_checker(scene: dict, inflate: float = 0.015, T_flange_cam=None):
    """A collision checker for planning: the layout's obstacles grown by ``inflate`` [m] on every side,
    so paths chosen with it keep clear of what the safety gate (exact boxes) would refuse; with
    ``T_flange_cam`` also the wrist camera's housing against the grown boxes and the table."""
    from gpdap.kinematics.collision import CollisionChecker, Obstacle

    boxes = list(scene.get("obstacles", ()))
    obs = [Obstacle.from_box(o["center"], [v + 2 * inflate for v in o["size"]], float(o.get("yaw", 0.0)),
                             name=o.get("name", f"obstacle_{i}")) for i, o in enumerate(boxes)]
    checker = CollisionChecker(obstacles=tuple(obs))
    if T_flange_cam is None:
        return checker
    return CameraAwareChecker(checker, boxes, T_flange_cam, inflate)


def make_gate(scene: dict):
    from gpdap.kinematics.safety import SafetyGate

    return SafetyGate().with_obstacles(layout_obstacles(scene))


class MockBackend:
    name = "mock"

    def __init__(self, config, scene: dict | None = None, *, enable: bool = True):
        from gpdap.drivers.piper import PiperArm
        from sim_mock.camera import MockD405
        from sim_mock.firmware import MockPiper
        from sim_mock.reset import generate_scene
        from sim_mock.scene_spec import SceneSpec
        from sim_mock.world import World

        spec = SceneSpec.from_dict(scene) if scene is not None else generate_scene(config.level, config.seed,
                                                                                 config.placement)
        self.scene = spec.to_dict()
        self.T_flange_cam_true = np.asarray(spec.T_flange_cam, float)
        self.calibration = {"source": "mock true mount", "T_flange_cam": self.T_flange_cam_true.tolist()}
        self.T_flange_cam = self.T_flange_cam_true
        if config.calib:
            from gpdap.calibration import load_calibration

            cal = load_calibration(config.calib)
            self.T_flange_cam = np.asarray(cal.T_flange_cam, float)
            self.calibration = {"source": str(config.calib), "T_flange_cam": self.T_flange_cam.tolist(),
                                "method": cal.method, "residuals": dict(cal.residuals)}
        self.world = World.from_scene(spec, T_flange_cam=self.T_flange_cam_true)
        self.target = spec.target.name
        channel = f"gpdap-trial-{os.getpid()}-{next(_channels)}"
        self.mock = MockPiper(channel, "virtual", realtime=False, world=self.world, seed=config.seed,
                              slow_every=MOCK_SLOW_EVERY).start()
        self.gate = make_gate(self.scene)
        self.planner_collision = planning_checker(self.scene, T_flange_cam=self.T_flange_cam)
        self.arm = PiperArm(channel, "virtual", clock=self.mock.clock, safety=self.gate)
        try:
            self.arm.connect()
            if enable:
                self.arm.enable()
            self.camera = MockD405(self.world, resolution=(config.spec.camera_width, config.spec.camera_height),
                                   seed=config.seed, noise=config.noise)
            self.camera.connect()
        except BaseException:
            self.close()
            raise
        self._z_before = None

    @property
    def clock(self):
        return self.arm.clock

    def start(self, confirm) -> None:
        """The mock's world already holds the scene with the arm at its start pose."""

    def metrics(self) -> dict:
        from sim_mock import metrics as M

        vis = M.visibility(self.world, self.target, intrinsics=self.camera.intrinsics)
        col = M.collision(self.world, self.target)
        return {"visibility": vis.fraction, "distance": M.proximity(self.world, self.target),
                "collision": col.collided, "collision_pairs": [list(p) for p in col.pairs]}

    def collided(self) -> bool:
        from sim_mock import metrics as M

        return M.collision(self.world, self.target).collided

    def before_lift(self) -> None:
        self._z_before = float(self.world.box_pose(self.target)[2, 3])

    def lifted(self, min_rise: float) -> bool | None:
        from sim_mock import metrics as M

        return M.is_lifted(self.world, self.target, z_before=self._z_before, min_rise=min_rise)

    def close(self) -> None:
        arm = getattr(self, "arm", None)
        try:
            if arm is not None and arm.is_connected:
                arm.stop()  # leave the arm stopped (damped e-stop), always
                arm.wait(0.01)  # simulated clock: let the mock firmware take the stop before it is shut down
        finally:
            if arm is not None:
                arm.disconnect()
            if getattr(self, "camera", None) is not None:
                self.camera.disconnect()
            self.mock.stop()
            self.world.close()


class RealBackend:
    name = "real"

    def __init__(self, config, scene: dict | None = None, *, enable: bool = True):
        from gpdap.calibration import load_calibration
        from gpdap.drivers.piper import PiperArm

        if not config.calib:
            raise ConfigError("the real backend needs a hand-eye calibration: pass --calib calib/handeye.yaml "
                              "(make one with `gpdap calibrate --backend real`)")
        cal = load_calibration(config.calib)  # CalibrationError names the file and the problem
        if getattr(cal, "source", "real") != "real":
            from gpdap.errors import CalibrationError

            raise CalibrationError(f"{config.calib}: is a {cal.source} calibration, not one of the real arm; run "
                                   f"`gpdap calibrate --backend real --out {config.calib}`")
        self.T_flange_cam = np.asarray(cal.T_flange_cam, float)
        self.calibration = {"source": str(config.calib), "T_flange_cam": self.T_flange_cam.tolist(),
                            "method": cal.method, "residuals": dict(cal.residuals)}
        if scene is None:
            from sim_mock.reset import generate_scene

            scene = generate_scene(config.level, config.seed, config.placement).to_dict()
        self.scene = scene
        self.gate = make_gate(scene)
        self.planner_collision = planning_checker(scene, T_flange_cam=self.T_flange_cam)
        self.arm = PiperArm(config.can_channel, "socketcan", safety=self.gate)
        self.arm.connect()  # DriverInitError: interface missing / down / no feedback, with the likely cause
        try:
            from gpdap.drivers.d405 import D405Camera

            self.camera = D405Camera(width=config.spec.camera_width, height=config.spec.camera_height)
            self.camera.connect()
        except BaseException:
            self.close()
            raise
        self._enable = enable
        self._target_c = np.asarray(scene["target"]["center"], float)

    def start(self, confirm) -> None:
        """Show the layout and the first planned motion (to the scene's start pose), ask, then enable and move."""
        from gpdap.kinematics.trajectory import plan_joint_trajectory

        q_start = np.asarray(self.scene["initial_q"], float)
        plan = plan_joint_trajectory(self.arm.state.q, q_start, gate=self.gate)
        if confirm is not None and not confirm(self.scene, plan):
            raise ConfigError("the operator did not confirm the layout and the first motion; nothing was moved")
        if self._enable:
            self.arm.enable()
            self.arm.stream(plan)

    @property
    def clock(self):
        return self.arm.clock

    def metrics(self) -> dict:
        p = forward_kinematics(self.arm.state.q)[:3, 3]
        return {"visibility": None, "distance": float(np.linalg.norm(p - self._target_c)), "collision": False}

    def collided(self) -> bool:
        return False  # the firmware's collision status stops the stream with a DriverOperationError

    def before_lift(self) -> None:
        pass

    def lifted(self, min_rise: float) -> bool | None:
        return None  # the operator judges it

    def close(self) -> None:
        try:
            if self.arm.is_connected:
                self.arm.stop()
        finally:
            self.arm.disconnect()
            if getattr(self, "camera", None) is not None:
                self.camera.disconnect()


def open_backend(config, scene: dict | None = None, *, enable: bool = True):
    if config.backend == "mock":
        return MockBackend(config, scene, enable=enable)
    if config.backend == "real":
        return RealBackend(config, scene, enable=enable)
    raise ConfigError(f"unknown backend {config.backend!r}; choose one of mock, real")
