"""Where the paper's claims hold over controller period x boundary layer x sensing: the map,
its record store, report and heat maps."""
