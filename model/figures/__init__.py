"""The paper's model figures, one module each (``fig4``, ``fig5``, ``fig6``), run by
``epitool figure N``. Each module has ``run(out, *, quick, scheduler, workers) -> dict``:
simulations (through :func:`epimodel.sweep` where there are many), analysed by rendering and
the same epitool functions as the experiments, written into ``out`` with a ``figure.json``.
"""
