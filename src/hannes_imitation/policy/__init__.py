"""The Diffusion Policy of the paper: config, normalizer, vision encoder, U-Net, diffusion,
checkpoints. Everything here needs the `policy` extra (torch, torchvision, diffusers)."""
