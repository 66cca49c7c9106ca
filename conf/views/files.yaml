# Views from any other multiview generator: views=files views.path=TILE.png (2x2 [[front, left], [back, right]])
# or views.paths=[front.png,left.png,back.png,right.png]
_target_: bagtrain.dress.views.FileViews
path: null
paths: null
