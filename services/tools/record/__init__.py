"""``biomow record``: inspect recordings (``info``) and write Foxglove-decodable copies (``export``)."""
