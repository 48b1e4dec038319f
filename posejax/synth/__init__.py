"""Synthesis: a prepared scene directory in, rendered photo shards out.

Takes the scene directory of scene preparation and gives the synthesized
train and testB shards that training mixes with the real frames. In it:
the dense model (`dense` builds, stores and loads it, `dense_model` is the
built model and how it is drawn, `dense_config` its parameters), made by
plane-sweep stereo (`stereo`, on the frames of `stereo_views`), cleaned
depths (`depth_fill`) and per-view meshes (`meshing`) or one fused surface
(`fusion`, textured by `texturing`); the pose sampler (`sampler`), the
lighting variants and sky boxes (`shaders`), and the checks of what was
made: how close renders are to the real frames (`fidelity`) and how much of
each photo shows the place (`coverage`). The photos themselves are rendered
and written by `photos` (with the scene it renders, `scenes`); the
`synthesize` command parses its arguments.
"""
