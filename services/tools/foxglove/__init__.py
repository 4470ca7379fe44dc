"""``biomow foxglove``: the bus live in Foxglove, and the conversion ``biomow record export`` shares.

Foxglove decodes protobuf, JSON, ROS and flatbuffer payloads, not the bus's msgpack envelopes, so
both paths turn each message into what Foxglove knows: frames into ``foxglove.CompressedImage``,
poses into a ``foxglove.FrameTransform`` (lawn → robot), everything else into JSON with the JSON
Schema of its pydantic model (:mod:`services.tools.foxglove.convert`).
"""
