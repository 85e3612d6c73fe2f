"""BVH text for tests that write their own mocap files: a hierarchy's lines from a tree."""


def hierarchy_lines(root, children: dict, name_of: dict, offset_of: dict, end_site=(0, 1, 0)):
    """The HIERARCHY section's lines (ROOT with 6 channels, JOINTs with 3, ZXY rotations; an End
    Site on each leaf) of the tree ``children`` (role -> child roles) from ``root``, each joint
    named ``name_of[role]`` at ``offset_of[role]``; and the roles in the file's (channel) order."""
    lines, order = ["HIERARCHY"], []

    def emit(role, depth):
        pad = "  " * depth
        order.append(role)
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {name_of[role]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:.4f}' for v in offset_of[role])}")
        position = "6 Xposition Yposition Zposition" if depth == 0 else "3"
        lines.append(f"{pad}  CHANNELS {position} Zrotation Xrotation Yrotation")
        for child in children[role]:
            emit(child, depth + 1)
        if not children[role]:
            tip = " ".join(f"{v:g}" for v in end_site)
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {tip}", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    emit(root, 0)
    return lines, order
