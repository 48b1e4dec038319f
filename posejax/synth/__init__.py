"""Synthesis: a prepared scene directory in, rendered photo shards out.

Takes the scene directory of scene preparation and gives the synthesized
train and testB shards that training mixes with the real frames. In it:
plane-sweep stereo (`stereo`) and the textured dense model built from it
(`dense`), the pose sampler (`sampler`), the lighting variants and sky boxes
(`shaders`), and the checks of what was made: how close renders are to the
real frames (`fidelity`) and how much of each photo shows the place
(`coverage`). The `synthesize` command drives them.
"""
