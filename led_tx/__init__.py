"""Host side of the drone LED transmitter: LED frames, serial link to the Arduino UNO."""
