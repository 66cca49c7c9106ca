# Procedural objects (no files, no downloads): compositions of 1..max_parts primitives - boxes, cylinders,
# cones, capsules, tori, spheres, extruded star polygons - with random proportions, colours and orientations.
# Object i of a seed is always the same (its own generator); written once as PLY files into folder.
#   bag-build task=objects meshes=procedural meshes.num_objects=5000 out_dir=out/objects_procedural
_target_: bagdata.objects.procedural.ProceduralSource
folder: ${out_dir}/procedural_meshes
num_objects: 2000         # distinct objects (samples: num_objects x source.samples_per_object)
seed: ${seed}             # the build's seed
max_parts: 3              # primitives per object: 1..max_parts
segments: 24              # sections of the round primitives
