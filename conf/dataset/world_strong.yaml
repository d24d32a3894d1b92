# The default world under strong appearance change between visits (dusk, fog, rain, moved cars, noise).
defaults:
  - world
  - _self_

appearance: strong
label: world_strong
