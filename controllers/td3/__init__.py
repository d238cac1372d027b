"""The paper's TD3 response-shaping agent: environment, presets, training, model store, controller.

- :mod:`controllers.td3.env`: the Gymnasium environment with the paper's observation and reward
  (importing it registers ``ResponseShaping-v0``), which are :mod:`controllers.td3.observation`'s and
  :mod:`controllers.td3.reward`'s;
- :mod:`controllers.td3.agent`: an agent's configuration (:class:`~controllers.td3.agent.AgentConfig`),
  its hash and label; a preset is one way to make one;
- :mod:`controllers.td3.presets`: Tables I-III as named presets (light, no torch);
- :mod:`controllers.td3.train`: training with stable-baselines3 (the reference trainer);
- :mod:`controllers.td3.store`: trained policies on disk, verified on load (keys and labels:
  :mod:`controllers.td3.store_keys`; an entry's files and checks: :mod:`controllers.td3.store_records`;
  :mod:`controllers.td3.migrate` converts a store of format 1);
- :mod:`controllers.td3.controller`: a stored policy as a benchmark controller.

Submodules are imported on demand so that listing presets does not load torch.
"""
