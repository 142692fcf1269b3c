"""A run on several hosts: what ``--zenoh`` adds to a command's loop (`run`) and the
figure's publisher (`publisher`), on `driver.zenoh`'s sessions, keys and e-stops.

(`driver.zenoh` is what the inputs need too, so it imports nothing of the loop.)
"""
