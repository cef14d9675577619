"""The room as declared: the scene spec (room, furniture, gate, course, camera rig) and pinhole cameras."""
