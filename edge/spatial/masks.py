"""Instance masks: the ``Segmenter`` interface and its string registry.

    segmenter = SEGMENTERS.resolve("rgbd")(MaskConfig())
    mask = segmenter.segment(frame)          # (H, W) int32, 0 = no instance

Backends:

========  ==========================================================================================
rgbd      :class:`~progvlm.edge.spatial.rgbd_masks.RGBDSegmenter`: class-agnostic, from colour and
          depth alone (support-plane removal, depth and CIELAB colour edges, connected components,
          ids tracked across frames). The default.
oracle    :class:`OracleSegmenter`: the camera's own mask. In the simulator that is the renderer's
          segmentation (the ground truth), so it is for ablations only: no robot has it.
========  ==========================================================================================

A learned segmenter (a SAM-class model, or a VLM's panoptic output as in the paper) plugs in as
one more subclass registered here or through the ``progvlm.segmenters`` entry-point group, so
the edge never imports its library until it is asked for by name.
"""

from __future__ import annotations

import abc

import numpy as np
import numpy.typing as npt
from progvlm.common.errors import ConfigError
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
    """The camera's own mask, unchanged. In the simulator, the renderer's segmentation: ablations only."""

    reads_camera_mask = True

    def segment(self, frame: RGBDFrame, T_base_ee: FloatArray | None = None) -> Mask:
        if frame.mask is None:
            raise ConfigError("mask 'oracle' needs a camera that delivers an instance mask; this frame has "
                              "none. Use mask 'rgbd' (available: " + ", ".join(SEGMENTERS.names()) + ")")
        return np.asarray(frame.mask, dtype=np.int32)


SEGMENTERS: Registry[Segmenter] = Registry("segmenter", Segmenter, "progvlm.segmenters")
SEGMENTERS.register("oracle", "progvlm.edge.spatial.masks:OracleSegmenter")
SEGMENTERS.register("rgbd", "progvlm.edge.spatial.rgbd_masks:RGBDSegmenter")
