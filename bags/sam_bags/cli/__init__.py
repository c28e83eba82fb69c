"""The command-line tools around the bag library: ``sam-record`` (:mod:`.record`), ``sam-replay``
(:mod:`.replay`), ``sam-analyze`` (:mod:`.analyze`) and ``python -m sam_bags.info`` (:mod:`.info`)."""
