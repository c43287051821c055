"""LARM checkpoints scored (`artgen larm test`), beside `larm/` (the model) and `recon/`
(reconstruction, whose `artgen eval` scores reconstructed objects): the held-out table
against the nearest input view (`heldout`); on paired samples (`paired`) the state
response (`response`), the region PSNR (`regions`), all measured at once (`measures`),
and pictures (`strips`); mask thresholds fitted on training samples (`calibrate`) and
training curves (`curves`). Scores come from `artgen.metrics`.
"""
