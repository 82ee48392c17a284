"""simdata: a synthetic surround-camera BEV dataset generated from highway-env rollouts."""
