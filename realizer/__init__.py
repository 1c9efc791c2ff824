"""The realizer: characters, pawns and layered gaze controllers under a clock it is given."""
