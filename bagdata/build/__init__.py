"""The dataset job behind ``bag-build``: plan (:mod:`.plan`), workers (:mod:`.worker`), backends
(:mod:`.distribute`), manifest (:mod:`.manifest`), previews (:mod:`.preview`) and the job (:mod:`.job`)."""
