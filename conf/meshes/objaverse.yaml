# Objects the objaverse package downloaded (objaverse.load_objects): <root>/glbs/<group>/<uid>.glb and
# <root>/object-paths.json.gz. Nothing is downloaded here; uids not in the cache are listed as skipped.
_target_: bagdata.objects.sources.ObjaverseSource
root: ~/.objaverse/hf-objaverse-v1
uids: null                # a file of uids (one per line, or a JSON list) or a list; null: every GLB in the cache
up_axis: y                # glTF is +Y up
