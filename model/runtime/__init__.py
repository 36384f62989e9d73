"""What a run needs besides the network: the device, the dataset's config, feature sources and
checkpoints."""
