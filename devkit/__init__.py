"""Reading side, built on the official nuscenes-devkit."""
