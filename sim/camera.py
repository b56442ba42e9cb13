"""``SimCamera``: the wrist RGB-D camera as a :class:`~progvlm.edge.interfaces.Camera`; ``SimFixedCamera``: the
scene camera fixed in the base frame, the same way.

``SimCamera(world=robot.world)`` shares the robot's world. Frames exist at camera
ticks of ``1 / rate_hz`` in sim time; ``read_latest`` renders lazily, at most once per
tick, at the current state, stamping the frame with the sim time it shows. Each frame
carries:

* ``rgb`` (H, W, 3) uint8, shaded, no shadows or anti-aliasing;
* ``depth_m`` (H, W) float32 along the optical axis, through :mod:`~progvlm.sim.depth_noise`;
* ``mask`` (H, W) int32 class-agnostic instance ids: each task object gets a stable,
  seeded, arbitrary id in [1, 9999]; table, robot and background are 0;
* ``K`` (pixel-index convention) and ``T_ee_cam`` (:data:`progvlm.sim.world.T_EE_CAM`, the nominal mount:
  with the hand-eye fault the camera renders from ``world.T_ee_cam_true`` instead, and the frame does not say so);
* ``T_base_ee`` sampled with the frame.

The ``drop_frame_prob`` fault loses whole ticks (seeded per tick) and the freeze fault every tick
of its window, so a caller asking for a fresh frame can get ``StaleFrameError``, as with a real USB
camera; the flying-pixel, depth hole/NaN and pose-noise faults (:mod:`progvlm.sim.faults`) corrupt each frame made. Sim time
advances inside robot commands; when a caller wants a fresher frame than exists and
no command is running, ``read_latest`` lets the world run (robot holding still) to the
next camera tick first, so an idle edge never waits on a frozen clock.
"""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt
from progvlm.common.errors import ConfigError, NotConnectedError, StaleFrameError
from progvlm.edge.interfaces import Camera, FloatArray, RGBDFrame, fixed_camera_pose
from progvlm.sim.depth_noise import DepthNoiseConfig, apply_depth_noise
from progvlm.sim.faults import corrupt_depth, perturb_pose
from progvlm.sim.render import CameraRenderer
from progvlm.sim.sensor_faults import add_flying_pixels
from progvlm.sim.shared import shared_world
from progvlm.sim.world import T_EE_CAM, CameraConfig, FixedCameraConfig, World


def instance_id_lut(world: World) -> npt.NDArray[np.int32]:
    """geom id -> instance id (0 for the robot, table and anything not a task object)."""
    m = world.model
    names = [o.name for o in world.scene.objects]
    rng = np.random.default_rng([world.seed, 0x1D5])
    ids = rng.choice(np.arange(1, 10000), size=len(names), replace=False)
    body_to_id = {int(m.body(n).id): int(i) for n, i in zip(names, ids, strict=True)}
    lut = np.zeros(m.ngeom + 1, dtype=np.int32)  # last entry: background (-1)
    for g in range(m.ngeom):
        lut[g] = body_to_id.get(int(m.geom_bodyid[g]), 0)
    return lut


class SimCamera(Camera):
    name = "sim"
    mj_camera = "wrist_cam"
    """The MuJoCo camera rendered."""
    stream_key: tuple[int, ...] = ()
    """Appended to the keys of every seeded draw (frame drops, noise, faults), so two cameras of one world
    draw independently; empty for the wrist camera."""

    def __init__(
        self,
        world: World | None = None,
        *,
        config: CameraConfig | None = None,
        noise: DepthNoiseConfig | None = None,
    ) -> None:
        if world is None:
            world = shared_world()
        self.world = world
        self.config = config or world.config.camera
        base_noise = noise or DepthNoiseConfig(min_range_m=self.config.min_range_m,
                                               max_range_m=self.config.max_range_m)
        self.noise = base_noise.scaled(world.faults.depth_noise_scale)
        self.K = self.config.K
        self.T_ee_cam = T_EE_CAM.copy()
        self._renderer: CameraRenderer | None = None
        self._lut = instance_id_lut(world)
        self._period_ns = int(round(1e9 / self.config.rate_hz))
        self._tick = -1
        self._frame: RGBDFrame | None = None
        self._seq = 0
        self._connected = False
        self.render_s = 0.0
        """Wall seconds spent making wrist frames (rendering RGB, depth and mask; the depth-noise model)."""

    def connect(self) -> None:
        if self._renderer is None:
            self._renderer = CameraRenderer(self.world.model, self.mj_camera, self.config.width, self.config.height)
        self._connected = True

    def disconnect(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._connected = False

    def now_ns(self) -> int:
        return self.world.sim_time_ns

    def read_latest(self, max_age_ms: float) -> RGBDFrame:
        """The newest frame. If it is too old and no robot command is running, sim time is
        first advanced to the next camera tick (the robot holds still), as time would pass
        on hardware while waiting; a dropped tick then still raises ``StaleFrameError``."""
        if not self._connected:
            raise NotConnectedError("SimCamera is not connected; call connect() or use 'with camera:'")
        self._service_tick()
        if self._is_stale(max_age_ms) and self.world.advance_idle((self._tick + 1) * self._period_ns / 1e9):
            self._service_tick()
        if self._frame is None:
            raise StaleFrameError("no wrist frame yet (all frames since start were dropped)")
        age_ms = (self.now_ns() - self._frame.stamp_ns) / 1e6
        if age_ms > max_age_ms:
            raise StaleFrameError(f"newest wrist frame is {age_ms:.1f} ms old, more than max_age_ms={max_age_ms}")
        return self._frame

    def _service_tick(self) -> None:
        tick = self.now_ns() // self._period_ns
        if tick > self._tick:
            self._tick = tick
            faults = self.world.faults
            drop = np.random.default_rng([self.world.seed, 0xD5, int(tick), *self.stream_key]).random() < faults.drop_frame_prob
            if not drop and not faults.frozen(self.now_ns() / 1e9):
                self._frame = self.capture()

    def _is_stale(self, max_age_ms: float) -> bool:
        return self._frame is None or (self.now_ns() - self._frame.stamp_ns) / 1e6 > max_age_ms

    def capture(self) -> RGBDFrame:
        """Render a frame of the current state now (ignores the tick clock and frame drops)."""
        if self._renderer is None:
            raise NotConnectedError("SimCamera is not connected; call connect() or use 'with camera:'")
        w = self.world
        t0 = time.perf_counter()
        with w.lock:
            self._renderer.update(w.data)
            rgb = self._renderer.render_rgb()
            depth, geoms = self._renderer.render_depth_geoms()
            stamp, T_base_ee = w.sim_time_ns, w.T_base_ee()
        self._seq += 1
        rng = np.random.default_rng([w.seed, 0xDE, self._seq, *self.stream_key])
        fault_rng = np.random.default_rng([w.seed, 0xFA, self._seq, *self.stream_key])
        depth_m = apply_depth_noise(depth, self.noise, rng)
        depth_m = add_flying_pixels(depth_m, depth, w.faults.flying_pixel_frac, self.noise, fault_rng)
        depth_m = corrupt_depth(depth_m, w.faults, fault_rng)
        frame = RGBDFrame(rgb=rgb, depth_m=depth_m, K=self.K.copy(), stamp_ns=stamp, seq=self._seq,
                          mask=self._lut[geoms], **self._pose(T_base_ee, fault_rng))
        self.render_s += time.perf_counter() - t0
        return frame

    def _pose(self, T_base_ee: FloatArray, fault_rng: np.random.Generator) -> dict[str, FloatArray]:
        """The frame's pose fields: the nominal hand-eye extrinsic and the (pose-noise) EE pose."""
        return {"T_ee_cam": self.T_ee_cam.copy(), "T_base_ee": perturb_pose(T_base_ee, self.world.faults, fault_rng)}


class SimFixedCamera(SimCamera):
    """The scene camera fixed in the base frame (``fixed_cam``, pose ``WorldConfig.fixed_camera``), through the
    same interface and with the same depth model and faults as the wrist camera (but the hand-eye error and
    pose noise, which belong to the wrist). Its frames carry ``T_base_cam`` and the true ``T_base_ee`` sampled
    with them, and ``T_ee_cam`` derived from both (:func:`~progvlm.edge.interfaces.fixed_camera_pose`).
    ``SimFixedCamera(world=robot.world)``; without ``world=`` it attaches to the shared world."""

    name = "sim-fixed"
    mj_camera = "fixed_cam"
    stream_key = (1,)

    def __init__(self, world: World | None = None, *, config: FixedCameraConfig | None = None,
                 noise: DepthNoiseConfig | None = None) -> None:
        world = world if world is not None else shared_world()
        if config is not None and config != world.config.fixed_camera:
            raise ConfigError("the fixed camera's pose and optics are built into the world: pass "
                              "WorldConfig(fixed_camera=...) to World(...), not config= here")
        super().__init__(world, config=world.config.fixed_camera, noise=noise)
        self.T_base_cam = world.config.fixed_camera.T_base_cam

    def _pose(self, T_base_ee: FloatArray, fault_rng: np.random.Generator) -> dict[str, FloatArray]:
        return {"T_ee_cam": fixed_camera_pose(self.T_base_cam, T_base_ee), "T_base_ee": T_base_ee.copy(),
                "T_base_cam": self.T_base_cam.copy()}
