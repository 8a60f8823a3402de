"""The assignment's points per problem (one place: the grader and the release use them)."""
POINTS = {"A-1": 10, "A-2": 10, "A-3": 10, "A-4": 10, "A-5": 10,
          "B-1": 15, "B-2": 20, "B-3": 15}
#: Points carried by the public tests (the student release's); the hidden tests carry the rest.
PUBLIC_POINTS = {"A-1": 3, "A-2": 3, "A-3": 3, "A-4": 3, "A-5": 3,
                 "B-1": 4.5, "B-2": 6, "B-3": 4.5}
