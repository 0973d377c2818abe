# Device diagnostic (not part of the package): with KEYDUMP=DIR, every Python process writes, per
# persistent-cache key it computes, the module's IR (debug info stripped) and its serialized compile
# options under DIR/<pid>/, so a compile process's modules can be diffed against the run's.
import os

base = os.environ.get("KEYDUMP")
if base:
    import hashlib
    from pathlib import Path

    import jax._src.cache_key as ck

    original = ck.get
    folder = Path(base) / str(os.getpid())
    folder.mkdir(parents=True, exist_ok=True)

    def get(module, devices, compile_options, backend, *args, **kwargs):
        key = original(module, devices, compile_options, backend, *args, **kwargs)
        try:
            name = str(module.operation.attributes["sym_name"]).strip('"')
            with module.context:
                text = module.operation.get_asm(enable_debug_info=False)
            opts = compile_options.SerializeAsString()
            stem = f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:10]}-{hashlib.sha256(opts).hexdigest()[:10]}"
            if os.environ.get("KEYDUMP_IR"):
                (folder / f"{stem}.mlir").write_text(text)
                (folder / f"{stem}.opts").write_bytes(opts)
            with open(folder / "keys.txt", "a") as f:
                f.write(f"{stem} {key[-16:]}\n")
        except Exception:  # a diagnostic must not break the run
            import traceback

            with open(folder / "errors.txt", "a") as f:
                f.write(traceback.format_exc() + "\n")
        return key

    ck.get = get

    # Per XLA compile request: whether the persistent cache answered it, and how long it took
    # (lowering's share of a program's compile is then the runner's figure less this one).
    import threading
    import time

    import jax._src.compiler as jc

    hits: dict[int, str] = {}
    original_hit = jc.log_persistent_cache_hit
    original_miss = jc.log_persistent_cache_miss
    original_compile = jc.compile_or_get_cached

    def log_hit(module_name, cache_key):
        hits[threading.get_ident()] = "hit"
        return original_hit(module_name, cache_key)

    def log_miss(module_name, cache_key):
        hits[threading.get_ident()] = "miss"
        return original_miss(module_name, cache_key)

    def compile_or_get_cached(*args, **kwargs):
        begin = time.perf_counter()
        hits[threading.get_ident()] = "uncached"
        result = original_compile(*args, **kwargs)
        try:
            name = str(args[1].operation.attributes["sym_name"]).strip('"')
        except Exception:
            name = "?"
        with open(folder / "compiles.txt", "a") as f:
            f.write(f"{time.time():.1f} {name} {hits.get(threading.get_ident())} {time.perf_counter() - begin:.2f}\n")
        return result

    jc.log_persistent_cache_hit = log_hit
    jc.log_persistent_cache_miss = log_miss
    jc.compile_or_get_cached = compile_or_get_cached
