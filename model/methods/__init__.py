"""The collaborative detectors, and the one registry that names them and states what each can do
(:mod:`model.methods.registry`)."""
