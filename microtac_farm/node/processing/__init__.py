"""Pure image maths: the per-frame pipeline and SSIM. No I/O, no threads."""

from microtac_farm.node.processing.pipeline import process_frame
from microtac_farm.node.processing.ssim import SSIMReference, ssim

__all__ = ["process_frame", "ssim", "SSIMReference"]
