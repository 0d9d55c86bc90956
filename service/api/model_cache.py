"""In-process LRU cache of loaded models for predict (models are immutable, so never stale)."""

from __future__ import annotations

import threading
from collections import OrderedDict

from models_store import Store
from service.koopman.models import DynamicsModel, model_from_arrays
from service.robot import RobotProfile, stored_profile


class ModelCache:
    """Maps model id -> loaded ``DynamicsModel``; thread-safe (sync routes run in a pool)."""

    def __init__(self, size: int = 32) -> None:
        self.size = size
        self._items: OrderedDict[str, DynamicsModel] = OrderedDict()
        self._profiles: OrderedDict[str, RobotProfile] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, store: Store, model_id: str) -> DynamicsModel:
        with self._lock:
            if model_id in self._items:
                self._items.move_to_end(model_id)
                return self._items[model_id]
        # Loading happens outside the lock; two concurrent misses just load twice.
        model = model_from_arrays(store.load_model_arrays(model_id))
        with self._lock:
            self._items[model_id] = model
            self._items.move_to_end(model_id)
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return model

    def profile(self, store: Store, model_id: str) -> RobotProfile:
        """The robot profile of ``model_id`` (g1 for a model stored without one), cached: the
        MPC route needs it on every call that leaves the footprint or bounds out."""
        with self._lock:
            if model_id in self._profiles:
                self._profiles.move_to_end(model_id)
                return self._profiles[model_id]
        profile = stored_profile(store.get_model_meta(model_id))
        with self._lock:
            self._profiles[model_id] = profile
            while len(self._profiles) > self.size:
                self._profiles.popitem(last=False)
        return profile

    def evict(self, model_id: str) -> None:
        with self._lock:
            self._items.pop(model_id, None)
            self._profiles.pop(model_id, None)
