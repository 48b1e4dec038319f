"""Scene preparation: a capture in, a gravity-up metric scene directory out.

Takes a video or an image folder (or a built-in procedural place, which
`procedural` generates and films), and gives the scene directory that
synthesis and training read: the split frames with their poses, the camera,
points.ply and the real-frame shards. In it: frame decoding and the split
(`video`), which pairs SfM matches (`pairing`), SfM itself (`sfm`), the
world alignment (`align`), pose files in and out (`formats`), the label rows
(`labels`) and the scene directory's writer and reader (`scene_dir`).
"""
