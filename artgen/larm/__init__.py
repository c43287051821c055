"""The LARM model and what trains it: config, model, batch, losses, perceptual loss,
trainer, checkpoints, sample grids and inference. Torch, the data contract and the
loader it trains from (`artgen.shards`): nothing here imports the builder, the
renderers or reconstruction (artgen.recon)."""
