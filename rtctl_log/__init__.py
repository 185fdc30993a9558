"""`rtctl-log`: inspect, summarise, plot and export rtctl flight-recorder logs."""
