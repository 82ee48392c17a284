"""Rendering of the six surround cameras (pure numpy + OpenCV): images, depth and instance-id images."""

from simdata.render.appearance import Appearance, sample_appearance
from simdata.render.ground import TextureSpec
from simdata.render.renderer import RenderedFrame, Renderer

__all__ = ["Appearance", "RenderedFrame", "Renderer", "TextureSpec", "sample_appearance"]
