# The town as built, nothing randomized (the baseline of the domain-randomization experiments).
name: neutral-town
description: town, no randomizers (neutral look, clean sensors)
scene: town
randomizers: {}
