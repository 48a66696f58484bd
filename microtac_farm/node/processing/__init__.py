"""Pure image maths: the per-frame pipeline and SSIM. No I/O, no threads."""

from microtac_farm.node.processing.pipeline import process_frame
from microtac_farm.node.processing.reference import INPUTS, model_input, reference_difference
from microtac_farm.node.processing.ssim import SSIMReference, ssim

__all__ = ["process_frame", "ssim", "SSIMReference", "INPUTS", "model_input", "reference_difference"]
