"""Intel RealSense D4xx as a progvlm ``Camera`` (pyrealsense2, from the ``real`` extra).

Depth is aligned to colour, so ``K`` is the colour stream's intrinsics; depth is
float32 metres (0 = no return). RealSense cameras have no instance segmenter:
``mask`` is None and perception falls back to depth clustering.

``T_ee_cam`` is the hand-eye calibration, camera optical frame (z forward) in the
end-effector frame. Pass it as a 16-number row-major string or a 4x4 array; the
default is the identity, which is only right for bench tests, so the edge logs a
warning. A camera fixed in the cell instead gets ``T_base_cam`` (its optical frame in the robot base frame,
the same formats): its frames then carry it, and the edge derives ``T_ee_cam`` from the robot state it folds
them with. Stamps are the host's monotonic clock at arrival, like ``RobotState``'s.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np
from progvlm.common.errors import DeviceError, NotConnectedError, StaleFrameError
from progvlm.edge.interfaces import Camera, FloatArray, RGBDFrame

log = logging.getLogger(__name__)


def parse_T(value: Any, name: str = "T_ee_cam") -> FloatArray:
    """A 4x4 homogeneous transform from an array or a string of 16 numbers."""
    arr = np.asarray([float(x) for x in str(value).replace(",", " ").split()] if isinstance(value, str) else value,
                     dtype=np.float64)
    if arr.size != 16:
        raise DeviceError(f"{name} needs 16 numbers, got {arr.size}")
    T = arr.reshape(4, 4)
    if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6):
        raise DeviceError(f"{name} must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
    return T


class RealSenseCamera(Camera):
    name = "realsense"

    def __init__(self, serial: str = "", width: int = 640, height: int = 480, fps: int = 30,
                 T_ee_cam: Any = None, T_base_cam: Any = None) -> None:
        self.serial, self.width, self.height, self.fps = serial, int(width), int(height), int(fps)
        self.T_base_cam = parse_T(T_base_cam, "T_base_cam") if T_base_cam is not None else None
        if T_ee_cam is None and T_base_cam is None:
            log.warning("RealSenseCamera without T_ee_cam: using identity; calibrate hand-eye before real use")
        self.T_ee_cam = parse_T(T_ee_cam) if T_ee_cam is not None else np.eye(4)
        self._pipe: Any = None
        self._align: Any = None
        self._K: FloatArray | None = None
        self._depth_scale = 0.001
        self._lock = threading.Lock()
        self._seq = 0

    def connect(self) -> None:
        try:
            import pyrealsense2 as rs  # noqa: PLC0415 - optional hardware dependency
        except ImportError as exc:
            raise DeviceError("the realsense camera needs pyrealsense2: pip install -e '.[real]'") from exc
        cfg = rs.config()
        if self.serial:
            cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        cfg.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as exc:
            raise DeviceError(f"cannot start RealSense {self.serial or '(any)'}: {exc}") from exc
        self._depth_scale = float(profile.get_device().first_depth_sensor().get_depth_scale())
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        self._K = np.array([[intr.fx, 0, intr.ppx], [0, intr.fy, intr.ppy], [0, 0, 1]], dtype=np.float64)
        self._align = rs.align(rs.stream.color)
        self._pipe = pipe

    def disconnect(self) -> None:
        if self._pipe is not None:
            self._pipe.stop()
            self._pipe = None

    def read_latest(self, max_age_ms: float) -> RGBDFrame:
        if self._pipe is None or self._K is None:
            raise NotConnectedError("RealSenseCamera is not connected; use it in a with block")
        with self._lock:
            frames = self._pipe.poll_for_frames()
            if not frames:
                frames = self._pipe.wait_for_frames(int(max(1.0, max_age_ms)))
            stamp = time.monotonic_ns()
            aligned = self._align.process(frames)
            depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
            if not depth or not color:
                raise StaleFrameError("no aligned RealSense frame within max_age_ms")
            age_ms = max(0.0, time.time() * 1e3 - float(frames.get_timestamp()))
            if frames.get_frame_timestamp_domain().name == "system_time" and age_ms > max_age_ms:
                raise StaleFrameError(f"newest RealSense frame is {age_ms:.0f} ms old (max {max_age_ms})")
            self._seq += 1
            depth_m = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(self._depth_scale)
            rgb = np.asanyarray(color.get_data()).copy()
        return RGBDFrame(rgb=rgb, depth_m=depth_m, K=self._K.copy(), T_ee_cam=self.T_ee_cam.copy(), stamp_ns=stamp,
                         seq=self._seq, mask=None,
                         T_base_cam=self.T_base_cam.copy() if self.T_base_cam is not None else None)
