"""The resolution of a grid reference: its own error, estimated at its zero level from
coarser solves, and which solver differences lie below it."""
