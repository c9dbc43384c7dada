"""Looking at converted graph datasets: the scene graph in rerun (:mod:`.scene_graph`), action plots
(:mod:`.action_plot`), both reading one episode through :mod:`.episode`."""
