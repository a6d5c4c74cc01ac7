"""The flight stack's perception and flocking as library modules, for `vswarm simulate`: the
detector as a sensor (``sensor``), the GM-PHD tracker (``phd``), Reynolds flocking with
migration (``flocking``) and the simulation that joins them (``simulate``)."""
