# A test sample's ground-truth views, input image and body: views=oracle views.shard=PATH views.key=KEY
_target_: bagtrain.dress.views.OracleViews
shard: null                     # a test shard file (e.g. out/build/test-000000.tar)
key: null                       # a sample key in it; null: the first sample
