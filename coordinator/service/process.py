"""The coordinator process shell: wires the Zenoh session, dispatcher, asset server, hello server
and control queryables around a :class:`~coordinator.service.loop.Coordinator`, runs its loop
and closes everything in order. No logic of its own."""

from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING, Any

from coordinator.service.control import queryable_handler
from coordinator.service.loop import Coordinator, CoordinatorConfig
from coordinator.service.objects import ObjectResolver
from coordinator.service.setup import BOFactory, BORestore, MetaLearner, default_bo_factory, default_bo_restore

if TYPE_CHECKING:  # pragma: no cover
    import zenoh

    from memory import MemoryStore
    from shared.transport import TransportConfig

log = logging.getLogger(__name__)


class CoordinatorService:
    """The coordinator process: Zenoh router session + dispatcher + asset server + control
    queryables around a :class:`Coordinator`. Use as a context manager, or :meth:`start` /
    :meth:`close`; :meth:`serve_forever` blocks."""

    def __init__(
        self,
        db: str,
        transport: TransportConfig,
        *,
        dispatch_config: Any = None,
        coordinator_config: CoordinatorConfig = CoordinatorConfig(),
        bo_factory: BOFactory = default_bo_factory,
        bo_restore: BORestore = default_bo_restore,
        meta: MetaLearner | None = None,
        live_copy_s: float | None = 2.0,
    ) -> None:
        self.db = db
        self.transport = transport
        self.dispatch_config = dispatch_config
        self.coordinator_config = coordinator_config
        self.bo_factory, self.bo_restore, self.meta = bo_factory, bo_restore, meta
        self.session: zenoh.Session | None = None
        self.store: MemoryStore | None = None
        self.dispatcher: Any = None
        self.assets: Any = None
        self.coordinator: Coordinator | None = None
        self._queryables: list[Any] = []
        self.hello: Any = None  # coordinator.hello.HelloServer (version skew refusals)
        self._thread: threading.Thread | None = None
        #: seconds between refreshes of the live copy ``farm.live.duckdb`` (None: no live copy)
        self.live_copy_s = live_copy_s
        self.live_copy: Any = None  # memory.live.LiveCopy

    def start(self, *, background: bool = True) -> CoordinatorService:
        """Open everything, resume unfinished campaigns, start the loop (in a thread by default)."""
        from coordinator.assets import AssetServer
        from coordinator.dispatch import DispatchConfig, Dispatcher
        from memory import MemoryStore
        from shared import keys
        from shared.transport import open_session

        try:
            self.store = MemoryStore.open(self.db)
            # user SQL arrives over the network: no files, URLs, extensions; configuration locked
            self.store.sandbox(memory_limit=self.coordinator_config.query_memory_limit)
            if self.live_copy_s is not None:  # a copy any DuckDB client can open (docs/schema.md "Live copy")
                from memory.live import LiveCopy

                self.live_copy = LiveCopy(self.store, interval_s=self.live_copy_s).start()
            self.session = open_session(self.transport)
            from coordinator.hello import HelloServer

            self.hello = HelloServer(self.session)  # first: a peer of another version is told at once
            self.dispatcher = Dispatcher(self.session, self.dispatch_config or DispatchConfig())
            resolver = ObjectResolver(self.store)
            self.assets = AssetServer(self.session, resolver.asset)
            self.coordinator = Coordinator(
                self.store,
                self.dispatcher,
                resolver=resolver,
                meta=self.meta,
                bo_factory=self.bo_factory,
                bo_restore=self.bo_restore,
                config=self.coordinator_config,
            )
            import coordinator.bo  # noqa: F401 - imported once here, not on the loop at the first submit

            self.coordinator.resume()
            for name in keys.CONTROL_NAMES:
                handler = queryable_handler(name, self.coordinator.inbox.put)
                self._queryables.append(self.session.declare_queryable(keys.control(name), handler))
            self.dispatcher.start()
        except BaseException:
            self.close()
            raise
        if background:
            self._thread = threading.Thread(target=self.coordinator.run, name="bofarm-coordinator", daemon=True)
            self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Run the loop on this thread until :meth:`stop` (e.g. from a signal handler)."""
        if self.coordinator is None:
            self.start(background=False)
        assert self.coordinator is not None  # noqa: S101
        self.coordinator.run()

    def stop(self) -> None:
        if self.coordinator is not None:
            self.coordinator.stop()

    def close(self) -> None:
        """Stop the loop and close the dispatcher, queryables, Zenoh session and memory."""
        if self.coordinator is not None:
            self.coordinator.stop()
        if self._thread is not None:
            # the loop finishes the item it is handling (a DuckDB write, a status reply) first
            self._thread.join(timeout=30)
            if self._thread.is_alive():
                log.warning("the coordinator loop did not stop within 30 s; closing anyway")
            self._thread = None
        for q in self._queryables:
            try:
                q.undeclare()
            except Exception:  # noqa: BLE001,S110 - closing anyway
                pass
        self._queryables.clear()
        if self.hello is not None:
            _close(self.hello)
            self.hello = None
        if self.assets is not None:
            _close(self.assets)
            self.assets = None
        if self.dispatcher is not None:
            _close(self.dispatcher)
            self.dispatcher = None
        if self.coordinator is not None:
            self.coordinator.close()
        if self.session is not None:
            try:
                self.session.close()
            except Exception:  # noqa: BLE001,S110
                pass
            self.session = None
        if self.live_copy is not None:
            self.live_copy.close()  # a last copy of what the loop wrote, before the memory closes
            self.live_copy = None
        if self.store is not None:
            self.store.close()
            self.store = None

    def __enter__(self) -> CoordinatorService:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _close(obj: Any) -> None:
    try:
        obj.close()
    except Exception as e:  # noqa: BLE001 - closing anyway
        log.warning("closing %s: %s", type(obj).__name__, e)
