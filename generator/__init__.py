"""Writing side: world description → MuJoCo → pictures → annotations → nuScenes tables."""
