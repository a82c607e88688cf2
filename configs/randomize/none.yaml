# The ideal robot of the MJCF: no field differs from its default, and a run compiles the same
# program as one without a randomize section.
