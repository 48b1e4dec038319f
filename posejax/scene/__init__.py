"""Scene preparation: a capture in, a gravity-up metric scene directory out.

Takes a video or an image folder (or a built-in procedural place, which
`procedural` generates and films), and gives the scene directory that
synthesis and training read: the split frames with their poses, the camera,
points.ply and the real-frame shards. In it: the preparation itself
(`pipeline`, which `python -m posejax.prepare` runs) and what it starts from
(`sources`), frame decoding and the split (`video`), which pairs SfM matches
(`pairing`), SfM itself (`sfm`), the world alignment (`align`) and the fits
it is made of (`fitting`), pose files in and out (`formats`), the label rows
(`labels`) and the scene directory's writer and reader (`scene_dir`).
"""
