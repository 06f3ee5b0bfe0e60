"""glTF 2.0 (.glb / .gltf): the container, reading, writing, in-place edits, motion on nodes, whole scenes, EXT_meshopt_compression and VRM."""
