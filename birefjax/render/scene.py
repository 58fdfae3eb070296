"""The render's scene: :class:`Scene`, everything a render needs besides the static settings.

Its own module so that the driver (:mod:`birefjax.render.image`) and the
stages (:mod:`birefjax.render.stages`) both import it and not each other.
"""

import equinox as eqx
import jax.numpy as jnp

from .camera import PinholeCamera

__all__ = ["Scene"]


class Scene(eqx.Module):
    """Everything a render needs besides the static settings.

    - ``medium``: :class:`~birefjax.medium.Medium` (traced values).
    - ``camera``: :class:`~birefjax.render.camera.PinholeCamera`.
    - ``bvh``: ``birefjax.geometry.BVH`` of the translucent solid.
    - ``samples``: ``birefjax.geometry.MeshSamples`` for the gather.
    - ``light``: ``birefjax.geometry.DirectionalLight`` (``to_light``,
      ``irradiance`` per channel).
    - ``light_angular_radius``: radians; the light's disk as seen in the
      specular reflection.
    - ``background``: ``(ch,)`` radiance of the environment (seen directly and
      in the specular reflection).
    - ``sample_tree``: :class:`birefjax.render.SampleTree` of
      ``samples.points`` for ``RenderSettings(gather="tree")`` (geometry
      only: a new medium or light keeps it; :func:`with_sample_tree`), or
      None. :func:`render_image` checks it against the points (fingerprint)
      and builds it for that call when it is missing or stale.
    - ``sample_thickness``: ``(M,)`` local wall thickness (mm) at each
      sample along −n (:func:`birefjax.geometry.local_thickness`; geometry
      only: a new medium keeps it; :func:`birefjax.render.with_sample_thickness`),
      or None; read only by ``RenderSettings(thickness="local")``.
    """

    medium: object
    camera: PinholeCamera
    bvh: object
    samples: object
    light: object
    light_angular_radius: jnp.ndarray
    background: jnp.ndarray
    sample_tree: object = None
    sample_thickness: object = None
