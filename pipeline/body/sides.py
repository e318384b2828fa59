"""A body's two sides in the two spellings gaitware uses: a letter in model, frame and array
names (``hip_l_flexion``, ``feet["l"]``), a word in tables and for people (``side = 'left'``)."""
LETTERS = ("l", "r")
NAMES = ("left", "right")
NAME = dict(zip(LETTERS, NAMES))      # "l" -> "left"
LETTER = dict(zip(NAMES, LETTERS))    # "left" -> "l"
