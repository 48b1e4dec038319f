"""posejax: learned 6-DOF camera relocalization from synthesized views.

    import posejax
    loc = posejax.load("stadium.posejax")   # python -m posejax.export made it
    poses = loc.predict(["photo.jpg"])      # posejax.poses.Poses

`import posejax` stays light: jax and the models load with the first call.
"""


def load(path):
  """A trained localizer (posejax.localizer.Localizer) from a .posejax file
  or a training workdir."""
  from posejax import localizer  # pylint: disable=g-import-not-at-top
  return localizer.load(path)
