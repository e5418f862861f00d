"""From a flat setting to a pure, jitted training program: the settings table
(:mod:`.settings`: every key's kind, type, range, default and destination), the presets
and validation (:mod:`.presets`), the program itself (:mod:`.program`: ``make_train`` ->
init / chunk / evaluate, vmapped over runs) and greedy-policy evaluation
(:mod:`.evaluation`).  Nothing here touches files or devices."""
