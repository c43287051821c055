"""The LARM model and what trains it: config, model, batch, losses, perceptual loss,
trainer, checkpoints, sample grids and inference. Torch and the data contract only:
nothing here imports the builder, the renderers or reconstruction (artgen.recon)."""
