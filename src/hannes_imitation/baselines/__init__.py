"""Baselines the Diffusion Policy is compared against: the segmentation-based visual-servo wrist
controller of Vasile et al. (the paper's Table IV). `load_visual_servo(segmenter_dir)` gives it
as a `Policy`; `hannes baseline train-segmenter` trains its segmenter."""

__all__ = ["ServoConfig", "VisualServoPolicy", "load_visual_servo"]


def __getattr__(name: str):
    """The visual servo's names, imported on first use: it loads mujoco (through sim.env), which
    `hannes --help` (importing `baselines.commands`, hence this package) must not."""
    if name in __all__:
        from . import visual_servo

        return getattr(visual_servo, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
