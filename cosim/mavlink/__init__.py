"""MAVLink: the batched codec and its compiled passes, message vocabulary, tlogs."""
