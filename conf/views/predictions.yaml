# Batch mode: each test sample's views from a predictions folder (bag-generate's <key>.png 2x2 frames),
# its image and body from its shard:  bag-dress views=predictions views.dir=out/preds/w_body shards=out/build
_target_: bagtrain.dress.views.PredictionViews
dir: null                       # the predictions folder (required)
