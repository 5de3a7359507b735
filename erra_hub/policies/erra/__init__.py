from erra_hub.policies.erra.configuration_erra import ErraConfig

__all__ = ["ErraConfig"]
