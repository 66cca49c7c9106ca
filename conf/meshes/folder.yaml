# Every mesh file under root (recursively): .glb .gltf .obj .ply .stl .off .3mf .dae (trimesh-readable).
_target_: bagdata.objects.sources.FolderSource
root: null                # the folder (required)
up_axis: y                # up axis of the files: y | z
z_up: ["*.3mf", "*.stl"]  # glob patterns (relative path or name) of files that are Z-up
