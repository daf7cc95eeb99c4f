# mujoco's bindings are compiled extension modules that ship no type stubs, so a type checker cannot
# see MjModel, MjData, mj_* or the mjt* enums; every attribute of the module is typed Any instead.
from typing import Any

def __getattr__(name: str) -> Any: ...
