# The anny body model. The one place its cache folder is set (built model data, ~0.9 GB; the first
# build takes 1-2 minutes). Used by body=anny, body=anny_who and the built-in garments.
_target_: bagdata.body.anny_body.AnnyBody
cache_dir: ~/.cache/bag/anny
