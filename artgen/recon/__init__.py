"""Reconstruction and its evaluation (`artgen eval`): view sources (the oracle's
renders, a LARM checkpoint's predictions), joint estimation, TSDF fusion of body and
part meshes, the articulated URDF asset, and the paper's metrics."""
