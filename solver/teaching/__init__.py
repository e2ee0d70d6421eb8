"""Teaching material that is data, not Qt: guided experiments (:mod:`.scenarios`)."""
