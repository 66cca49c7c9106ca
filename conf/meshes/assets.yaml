# Wearable assets as objects on their own, framed like Objaverse objects (centred, scaled to the window):
# any asset library of conf/assets (assets=builtin|makehuman|folder), written once as mesh files into folder.
#   bag-build task=objects meshes=assets                                  # the built-in garments
#   bag-build task=objects meshes=assets assets=makehuman assets.dir=../shared/assets/makehuman
_target_: bagdata.objects.asset_objects.AssetObjectSource
library: ${assets.library}
folder: ${out_dir}/asset_meshes
