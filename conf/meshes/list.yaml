# The mesh files named in a text file, one "PATH [y|z]" per line (# comments; relative to the list file).
_target_: bagdata.objects.sources.ListFileSource
list_file: null           # the list file (required)
up_axis: y
z_up: ["*.3mf", "*.stl"]
