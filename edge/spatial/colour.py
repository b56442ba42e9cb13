"""sRGB (8-bit) to linear RGB and CIELAB (D65), for colour edges.

Written out rather than taken from scikit-image (``skimage.color.rgb2lab``): it is the two
standard formulas below, and the edge extra would otherwise carry scikit-image for them alone.
The 8-bit input makes the sRGB decoding a 256-entry table, so a 640x480 frame costs one lookup.

    linear = ((s + 0.055) / 1.055) ** 2.4  (s > 0.04045, else s / 12.92)     # IEC 61966-2-1
    XYZ = M_sRGB linear;  L* = 116 f(Y/Yn) - 16,  a* = 500 (f(X/Xn) - f(Y/Yn)),  b* = 200 (f(Y/Yn) - f(Z/Zn))
    f(t) = t^(1/3) for t > (6/29)^3, else t / (3 (6/29)^2) + 4/29                 # CIE 1976
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
_S = np.arange(256) / 255.0
LINEAR_LUT = np.where(_S > 0.04045, ((_S + 0.055) / 1.055) ** 2.4, _S / 12.92)
M_XYZ = np.array([[0.4124564, 0.3575761, 0.1804375],
                   [0.2126729, 0.7151522, 0.0721750],
                   [0.0193339, 0.1191920, 0.9503041]])
WHITE_D65 = np.array([0.95047, 1.0, 1.08883])
LAB_EPS = (6.0 / 29.0) ** 3


def srgb_to_linear(rgb: npt.NDArray[np.uint8]) -> FloatArray:
    """(..., 3) uint8 sRGB -> (..., 3) linear RGB in [0, 1]."""
    out: FloatArray = LINEAR_LUT[np.asarray(rgb, dtype=np.uint8)]
    return out


def linear_to_lab(linear: FloatArray) -> FloatArray:
    """(..., 3) linear RGB -> (..., 3) CIELAB (L* in [0, 100])."""
    t = (linear @ (M_XYZ / WHITE_D65[:, None]).T)
    f: FloatArray = np.where(t > LAB_EPS, np.cbrt(t), t / (3 * (6.0 / 29.0) ** 2) + 4.0 / 29.0)
    lab = np.empty_like(f)
    lab[..., 0] = 116.0 * f[..., 1] - 16.0
    lab[..., 1] = 500.0 * (f[..., 0] - f[..., 1])
    lab[..., 2] = 200.0 * (f[..., 1] - f[..., 2])
    return lab


def srgb_to_lab(rgb: npt.NDArray[np.uint8]) -> FloatArray:
    """(..., 3) uint8 sRGB -> (..., 3) CIELAB."""
    return linear_to_lab(srgb_to_linear(rgb))
