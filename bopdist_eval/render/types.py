"""What the renderer and its backends share: errors, the posed instance, shading parameters.

Below both :mod:`bopdist_eval.render.renderer` and the backends, which import it (the renderer
loads a backend lazily, by name, so that no GL context exists at import).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class RendererError(RuntimeError):
    """Rendering failed for a reason a person can act on (bad input, wrong process)."""


class RendererUnavailable(RendererError):
    """The backend cannot run here: a missing package or no OpenGL context; the message says which."""


@dataclass(frozen=True)
class ShadingParams:
    """Phong shading of the RGB output (camera frame, light at infinity).

    The Phong model is evaluated at the vertices with the face normal (so faces are flat-shaded;
    models with vertex colours interpolate the shaded colour), which is what the faceted CAD models
    of BOP look like anyway and keeps the CPU rasteriser fast.
    light_direction: direction from the surface towards the light; the default lights along the
    optical axis from the camera. ambient, diffuse, specular: weights of the three terms;
    shininess: Phong exponent; color: RGB in [0, 1] of models added without vertex colors.
    The result is clipped to [0, 1] and stored as uint8.
    """

    light_direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    ambient: float = 0.3
    diffuse: float = 0.7
    specular: float = 0.2
    shininess: float = 20.0
    color: tuple[float, float, float] = (0.75, 0.75, 0.75)


@dataclass(frozen=True)
class RenderInstance:
    """One posed model: ``x_camera = R x_model + t`` (t in mm); tint multiplies its RGB colour."""

    obj_id: int
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,)
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
