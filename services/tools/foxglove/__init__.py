"""``biomow foxglove``: the bus live in Foxglove, and the conversion ``biomow record export`` shares.

Foxglove decodes protobuf, JSON, ROS and flatbuffer payloads, not the bus's msgpack envelopes, so
both paths turn each message into what Foxglove knows: frames into ``foxglove.CompressedImage``,
poses into a ``foxglove.FrameTransform`` (lawn → robot), a rarity map's spared cells into
``foxglove.ImageAnnotations`` over the camera image and its lawn spots into a ``foxglove.SceneUpdate``,
every other message (a rarity map too) into JSON with the JSON Schema of its pydantic model
(:mod:`services.tools.foxglove.convert`).
"""
