"""progvlm.edge.spatial: the edge's dual-layer perception (the paper's "Space Element
Segmentation and Pixel Registration" and "Spatial Network Management").

    from progvlm.edge.spatial import SpatialConfig, SpatialPipeline
    pipe = SpatialPipeline(SpatialConfig(), "attributes", "Dock the plug into the receptacle.")
    graph = pipe.update(frame, state)        # RGBDFrame, RobotState -> SceneGraph

One module per stage: ``projection`` (pixel -> base), ``partition`` (zones and
cubic elements), ``segments`` (instance masks, depth-clustering fallback),
``labeling`` (Labeler interface and the offline attribute labeler, which matches the
instruction's referring phrases, read by :mod:`progvlm.common.phrases`, to measured attributes),
``registration`` (rays to elements, denoising), ``support`` (table plane),
``ellipsoid`` (Khachiyan MVEE), ``envelopes`` (Gaussian envelopes by zone),
``components`` (1 mm bores, keyways, slots), ``network`` (tracks over time),
``scene_graph`` (relations and the wire message), ``frames`` (bad-frame checks),
``visibility`` (border cuts, occluders, in-view tests), ``pipeline`` (the stages in order),
``jit`` (numba kernels, cached on disk).
``config`` holds every setting and its default.
"""

from progvlm.edge.spatial.config import (
    EnvelopeConfig,
    FrameConfig,
    NetworkConfig,
    RegistrationConfig,
    SegmentConfig,
    SpatialConfig,
    ZoneConfig,
)
from progvlm.edge.spatial.labeling import LABELERS, AttributeLabeler, Label, Labeler, SegmentFeatures
from progvlm.edge.spatial.partition import Zone
from progvlm.edge.spatial.pipeline import SpatialPipeline
from progvlm.edge.spatial.scene_graph import classify, normalized_distances

__all__ = [
    "LABELERS",
    "AttributeLabeler",
    "EnvelopeConfig",
    "FrameConfig",
    "Label",
    "Labeler",
    "NetworkConfig",
    "RegistrationConfig",
    "SegmentConfig",
    "SegmentFeatures",
    "SpatialConfig",
    "SpatialPipeline",
    "Zone",
    "ZoneConfig",
    "classify",
    "normalized_distances",
]
