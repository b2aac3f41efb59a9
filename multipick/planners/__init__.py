"""Controllers and planners that act on the batched environment without learning."""
