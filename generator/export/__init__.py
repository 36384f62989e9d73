"""From a flight's scene and pixels to files: boxes, visibility, BEV maps, encoders, nuScenes tables.

Pure numpy; reads ``generator.scene`` records through small protocols, never MuJoCo.
"""
