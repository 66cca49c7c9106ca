# Built-in reconstruction (no weights): carve the rig cube with the four silhouettes, marching cubes,
# clean, colour from the views. The default back-end and the baseline.
_target_: bagdata.recon.visual_hull.VisualHull
grid_resolution: 256        # voxels per axis over the rig cube (= view resolution puts voxel centres on pixel centres)
alpha_threshold: 0.5
min_component_fraction: 0.01  # drop pieces with fewer faces than this share
smooth_iterations: 5        # Taubin passes on the extracted mesh
colour: true
depth_tolerance: 0.02       # metres behind the first hit still counted visible
sharpness: 2.0              # cosine exponent of the per-view colour blend
progress: false
