"""Instance masks: the ``Segmenter`` interface and its string registry.

    segmenter = SEGMENTERS.resolve("rgbd")(MaskConfig())
    mask = segmenter.segment(frame)          # (H, W) int32, 0 = no instance

Backends:

========  ==========================================================================================
rgbd      :class:`~progvlm.edge.spatial.rgbd_masks.RGBDSegmenter`: class-agnostic, from colour and
          depth alone (support-plane removal, depth and CIELAB colour edges, connected components,
          ids tracked across frames).
oracle    :class:`OracleSegmenter`: the camera's own mask (``rgbd`` for a camera without one). In the
          simulator that is the renderer's segmentation, the ground truth: no robot has it. The
          default for now (``SpatialConfig.mask``), because the paper's tasks do not yet succeed on
          ``rgbd`` masks (see docs/architecture.md, "Instance masks").
========  ==========================================================================================

A learned segmenter (a SAM-class model, or a VLM's panoptic output as in the paper) plugs in as
one more subclass registered here or through the ``progvlm.segmenters`` entry-point group, so
the edge never imports its library until it is asked for by name.
"""

from __future__ import annotations

import abc

import numpy as np
import numpy.typing as npt
from progvlm.common.registry import Registry
from progvlm.edge.interfaces import RGBDFrame
from progvlm.edge.spatial.config import MaskConfig

Mask = npt.NDArray[np.int32]
FloatArray = npt.NDArray[np.float64]


class Segmenter(abc.ABC):
    """Class-agnostic instance segmentation of one RGB-D frame.

    Contract: ``m = segment(frame)`` has ``m.shape == (frame.height, frame.width)``, dtype int32,
    ``m[v, u] = 0`` where no instance is (support surface, robot, background) and ``m[v, u] = i > 0``
    on the pixels of instance ``i``; ids say which pixels belong together, never what they are.
    Across calls on one scene an object that stays in view keeps its id:
    ``segment(f_t)[p_t] == segment(f_{t+1})[p_{t+1}]`` for the pixels ``p`` of the same object.
    """

    reads_camera_mask: bool = False
    """True only for a segmenter that passes the camera's own mask on; the pipeline hides
    ``frame.mask`` from every stage when this is False, so no stage can read a renderer's mask."""

    def __init__(self, config: MaskConfig | None = None) -> None:
        self.config = config or MaskConfig()

    @abc.abstractmethod
    def segment(self, frame: RGBDFrame, T_base_ee: FloatArray | None = None) -> Mask:
        """The instance mask of ``frame`` (see the class contract); ``T_base_ee`` is the tool pose
        sampled with it, for a frame that carries none (``frame.T_base_ee`` wins)."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget the ids of earlier frames (a new scene). Default: nothing is remembered."""


class OracleSegmenter(Segmenter):
    """The camera's own mask, unchanged; in the simulator, the renderer's segmentation (ablations only).
    A frame without one (a RealSense) is segmented by ``rgbd``, so a pipeline on this backend still runs
    on a camera that has no segmenter."""

    reads_camera_mask = True

    def __init__(self, config: MaskConfig | None = None) -> None:
        super().__init__(config)
        self._own: Segmenter | None = None

    def segment(self, frame: RGBDFrame, T_base_ee: FloatArray | None = None) -> Mask:
        if frame.mask is not None:
            return np.asarray(frame.mask, dtype=np.int32)
        if self._own is None:
            self._own = SEGMENTERS.resolve("rgbd")(self.config)
        return self._own.segment(frame, T_base_ee)

    def reset(self) -> None:
        if self._own is not None:
            self._own.reset()


SEGMENTERS: Registry[Segmenter] = Registry("segmenter", Segmenter, "progvlm.segmenters")
SEGMENTERS.register("oracle", "progvlm.edge.spatial.masks:OracleSegmenter")
SEGMENTERS.register("rgbd", "progvlm.edge.spatial.rgbd_masks:RGBDSegmenter")
