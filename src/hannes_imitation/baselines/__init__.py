"""Baselines the Diffusion Policy is compared against: the segmentation-based visual-servo wrist
controller of Vasile et al. (the paper's Table IV). `load_visual_servo(segmenter_dir)` gives it
as a `Policy`; `hannes baseline train-segmenter` trains its segmenter."""

from .visual_servo import ServoConfig, VisualServoPolicy, load_visual_servo

__all__ = ["ServoConfig", "VisualServoPolicy", "load_visual_servo"]
