"""The batched core: the semantics of one step for N robots at once, over arrays with a leading axis N."""
