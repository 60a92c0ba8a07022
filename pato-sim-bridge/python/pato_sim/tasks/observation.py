"""The observation vector's layout, shared by the tasks: named slices and per-dimension names."""


def observation_layout(slices):
    """`slices`: (name, size, axis letters or None) in order. Returns the spec's
    `observation_slices` (name, start, size) and `observation_names` (`name.axis`, or `name`)."""
    out, names, start = [], [], 0
    for name, size, axes in slices:
        out.append({"name": name, "start": start, "size": size})
        names.extend([name] if axes is None else [f"{name}.{a}" for a in axes])
        start += size
    return out, names
