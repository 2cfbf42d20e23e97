"""The station application: configuration files, building a station and acquiring a plate,
the journal, passports and their seals, the station lock, the decision rule, the plate run
behind ``harness accept`` and its checks of the options beforehand, progress, reports and
the passport schema."""
