"""``biomow calibrate``: the camera-to-ground homography from four marks, drawn over a photo to check it."""
