"""The emulated hardware: sensor bus with interface modules, lead-screw actuators and servo."""
