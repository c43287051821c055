"""LARM checkpoints scored (`artgen larm test`), beside `larm/` (the model) and `recon/`
(reconstruction, whose `artgen eval` scores reconstructed objects): the held-out table against the nearest input view, the state
response and region PSNR (`heldout`), mask thresholds fitted on training samples
(`calibrate`) and training curves (`curves`). Scores come from `artgen.metrics`.
"""
