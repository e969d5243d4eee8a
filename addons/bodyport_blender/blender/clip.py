def load_clip(*a, **k):
    raise NotImplementedError
