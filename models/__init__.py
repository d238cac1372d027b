"""The shipped model store, installed as the package ``response_shaping_bench_models``.

Not code: the folder holds trained TD3 agents (``<plant>/<name>/<trainer>-seed<S>/``, see
:mod:`controllers.td3.store`). It is a package only so that a non-editable install carries the
agents as package data and :func:`controllers.td3.store.shipped_root` finds them there.
"""
