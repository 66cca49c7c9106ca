# Built-in reconstruction (no weights): carve the rig cube with the four silhouettes, marching cubes,
# clean, colour from the views. The default back-end and the baseline.
_target_: bagtrain.recon.visual_hull.VisualHull
grid_resolution: 320        # voxels per axis over the rig cube (= view resolution puts voxel centres on pixel centres)
alpha_threshold: 0.5
min_component_fraction: 0.01  # drop pieces with fewer faces than this share
smooth_iterations: 5        # Taubin passes on the extracted mesh
color: true                 # color the mesh from the views (false: no vertex colors)
depth_tolerance: 0.02       # metres behind the first hit still counted visible
sharpness: 2.0              # cosine exponent of the per-view colour blend
cross_section: superellipse # box: the plain hull | superellipse: each slice's rectangles rounded (silhouettes kept)
exponent: 2.0               # superellipse exponent (2: ellipse; large: back to the box)
blur_voxels: 0.7            # Gaussian blur of the occupancy before marching cubes (no voxel staircase)
max_faces: 30000            # decimate larger meshes to about this many faces (0: keep all)
