"""``biomow map``: the biodiversity map of a lawn, from a density state directory or a recording."""
