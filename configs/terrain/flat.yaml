# The robot's floor plane, nothing added.
kind: flat
