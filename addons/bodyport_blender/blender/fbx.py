PRESETS = {}
def export_fbx(*a, **k):
    raise NotImplementedError
