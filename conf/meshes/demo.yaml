# The demo collection: meshes shipped in the pyvista wheel, written once as mesh files into folder.
_target_: bagdata.objects.demo.DemoSource
folder: ${out_dir}/demo_meshes
