"""The MAVLink layer shared by the bridge and the simulated fleet (written once).

* :mod:`.framing`     MAVLink 2 framing, CRC, fast codecs of the hot messages;
* :mod:`.px4`         PX4 custom modes;  :mod:`.ardupilot`  ArduCopter mode numbers;
* :mod:`.modes`       how to command each autopilot, its measured response, the loop to certify;
* :mod:`.signing`     MAVLink 2 signing keys;
* :mod:`.statustext`  chunked STATUSTEXTs joined;
* :mod:`.validate`    received messages checked at the boundary.
"""
