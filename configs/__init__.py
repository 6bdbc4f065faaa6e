"""The study and scenario files shipped with torchins, installed as the package `torchins.scenarios`: run one by
name from any folder (`torchins run paper_model2`); `torchins.scenario.builtin_scenarios()` lists them."""
